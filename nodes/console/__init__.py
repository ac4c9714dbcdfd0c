"""The operator's console: a web page for the running graph (``lightstage console``).

Subscribes ``topics`` (the ``topics`` parameter: every camera's ``*/frames`` (Frame), the lights'
``lights/session`` (SessionStart), ``lights/state`` (LightState) and ``lights/end`` (SessionEnd), the
separator's ``separated`` (SeparatedFrame: it keeps the newest of the validation pattern), ``maps``
(Maps), and every node's ``*/log`` (Log) and ``*/stats`` (Stats)) in latest mode: a slow browser, or
many, never slow the graph; frames it had no time for are dropped and counted like any latest-mode
subscriber's. Publishes nothing but its log and stats.

It serves ``http://HOST:PORT/`` (loopback by default; from another machine use an SSH tunnel,
``ssh -L 8080:127.0.0.1:8080 rig``): the nodes with their state, health, restarts, message rates and
drops (from the launcher's query socket and the Stats), the live log, session control (start with a
pattern set and a session name, abort), each camera's live preview with its histogram and a saturation
overlay (red) under the current pattern and polarization, the LED pattern on the sphere, the session's
progress, and the maps of the last session (specular normal, diffuse albedo, roughness, confidence) when
they arrive, with the validation rendering beside the photograph (``validation.py``: the maps rendered
under ``validation_pattern`` (default: the session's last; the session's newest that came if a console that fell behind
lost it) next to the separated photograph of that pattern, the difference and the
relative RMSE; computed once per maps message, at preview resolution, on the web server's thread). One WebSocket per page carries the updates: each page gets the newest state, at most
``update_hz`` times a second, never a queue. Commands go to the light controller through the launcher's
query socket (``query``, which ``lightstage console`` sets).
"""
