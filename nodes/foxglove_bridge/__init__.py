"""The graph's topics, live, in Foxglove or Lichtblick: a Foxglove WebSocket server (the Foxglove SDK's).

Subscribes ``topics`` (any schema, the ``topics`` parameter's names or globs; default every topic) in
latest mode: a slow viewer, or none, never slows the graph, and what it could not take is counted as the
latest-mode drops of its subscription. Publishes nothing on the graph but its log and stats; on the
WebSocket it offers each message as ``bag convert --to foxglove`` writes it (``messages/foxglove.py``):
images (photographs, separated images, maps) as ``foxglove.RawImage`` on ``<topic>`` or
``<topic>/<field>``, everything else as JSON with a ``lightstage.<Schema>`` JSON Schema.

Open ``ws://HOST:PORT`` from Foxglove ("Open connection", Foxglove WebSocket). It listens on loopback by
default; from another machine use an SSH tunnel (``ssh -L 8765:127.0.0.1:8765 rig``). The SDK's server
(0.30) speaks the ``foxglove.sdk.v1`` subprotocol only: a viewer that offers only ``foxglove.websocket.v1``
(older Lichtblick releases) is refused; ``bag convert --to foxglove`` serves those.
"""
