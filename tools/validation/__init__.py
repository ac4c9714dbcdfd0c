"""Validation that cannot agree with the estimator by construction.

``renderer`` is a second renderer of gradient photographs, written apart from
``messages.brdf``, ``nodes.camera.sim`` and the lookup tables (it imports none
of them: ``tests/test_architecture.py`` checks it), with model choices the
tables do not make. The accuracy benchmark and the acceptance tests measure
the estimator on its photographs as well as on the simulator's.
"""
