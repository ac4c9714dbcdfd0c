"""Rig calibration: solvers that turn photographs of known targets into the rig file (``messages/rig.py``).

One module per calibration, each a pure function of photographs and known
geometry, returning what it measured and its residuals:

* ``cameras``: ChArUco board views -> intrinsics, distortion, poses in the world frame;
* ``lights``: chrome balls under one LED at a time -> LED directions and positions;
* ``gains``: a white diffuse ball under one LED at a time -> gain per colour channel, dead LEDs;
* ``leaks``: chrome and diffuse balls under ``full`` in both states -> polarizer leaks per camera;
* ``check``: a session of the fixture -> how far its maps are from the fixture's known properties.

``frames`` reads a recorded session into linear images; ``recipes`` are the
sessions the light controller runs for each (``lightstage calibrate ...``).
"""
