"""Camera node: takes one photograph per light state; backends (sim, opencv, depthai) behind one interface.

Subscribes ``session`` (SessionStart) and ``state`` (LightState); publishes
``frames`` (Frame, tagged with pattern and polarization) and ``notices``
(FrameNotice: ready or not for each session, then ok or error for each state
it captures for). The session logic is in ``__main__.py``, the devices in
``backends.py``.

``sim/`` holds the physically based light-stage simulator (scenes, renderer,
sensor model) that is also the ground truth of every accuracy test.
"""
