"""Separator node: pairs cross and parallel frames and splits diffuse from specular.

Subscribes ``frames`` (Frame, from every camera), ``session``
(SessionStart) and ``end`` (SessionEnd, optional); publishes ``separated``
(SeparatedFrame). Pure logic: ``separate.py`` (the formulas; ``fused.py``
their compiled pass, loaded at the node's start), ``hdr.py`` (exposure sets
merged), ``pairing.py`` (the session bookkeeping, a state machine).
"""
