"""Light-controller node: runs capture sessions on the LED sphere.

Publishes ``session`` (SessionStart), ``state`` (LightState, once the LEDs
have latched and settled) and ``end`` (SessionEnd); subscribes ``notices``
(FrameNotice from every expected camera). The session is the state machine
of ``sequencer.py``; ``__main__.py`` wires it to the devices. Backends: ``sim``, ``serial``
(README.md documents the protocol for firmware), ``dmx`` (Enttec DMX USB Pro).
The lights go dark at the end of a session, on abort, on shutdown, and (for
serial) by the driver's own watchdog if the host goes silent.
"""
