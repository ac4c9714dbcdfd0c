"""Player node: republishes a recording's messages verbatim, so replays take the live path.

Publishes every recorded topic it is asked for, each on a port named after
the topic (its publications come from
the recording itself, read when the graph is checked); subscribes nothing.
Timing: the recorded one scaled by ``rate``, or (``rate: 0``) as fast as the
reliable subscribers take the messages.
"""
