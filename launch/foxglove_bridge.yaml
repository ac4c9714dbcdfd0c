# The running graph's topics, live, in Foxglove: a graph of one foxglove_bridge node, attached to it.
#   lightstage launch sim_capture                       # (any graph)
#   lightstage launch foxglove_bridge --attach -        # then connect Foxglove to ws://127.0.0.1:8765
#   lightstage launch foxglove_bridge --attach - port:=9000 topics:='["cam0/frames", "lights/state"]'
args:
  port: {default: 8765, type: int, help: "TCP port of the WebSocket server (loopback)"}
  host: {default: 127.0.0.1, type: str, help: "address to listen on (from another machine: an SSH tunnel)"}
nodes:
  - name: foxglove
    type: foxglove_bridge
    params:
      port: $(arg port)
      host: $(arg host)
