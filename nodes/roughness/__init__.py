"""Roughness node: per-pixel reflectance maps from a session's separated frames.

Subscribes ``separated`` (SeparatedFrame), ``session`` (SessionStart) and
``end`` (SessionEnd); publishes ``maps`` (Maps) and writes the map files.
Pure logic: ``moments.py`` (the formulas), ``lut.py`` (the tables),
``estimate.py`` (per-pixel maps), ``mapfiles.py`` (EXR/PNG/JSON),
``pipeline.py`` (one camera's session, shared with ``lightstage process``),
``collect.py`` (the session bookkeeping, a state machine).
"""
