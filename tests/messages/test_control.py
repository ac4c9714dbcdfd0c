"""The launcher's channels as a contract: typed, versioned, decoded with the wire format's checks."""

import pytest

from lightstage.messages.control import (TO_LAUNCHER, TO_NODE, CommandReply, NodeCommand, NodeHello, Query, QueryReply,
                              decode_control, encode_control, plain)
from lightstage.messages.types import Log
from lightstage.messages.wire import DecodeError, decode, encode, registered_schemas


def test_control_messages_round_trip_and_say_what_they_are():
    msg = CommandReply(name="lights", token="t", id=7, ok=True, result={"session": "s1", "steps": [1, 2.5, None]})
    got, meta = decode_control(encode_control(msg, source="lights", pub_id=3, seq=0), TO_LAUNCHER)
    assert got == msg and meta.schema == "CommandReply" and meta.version == 1 and meta.topic == "control"


def test_the_channels_carry_only_their_own_schemas():
    data = encode("control", Log(level="info", event="x", text=""), seq=0, source="n", pub_id=1)
    with pytest.raises(DecodeError, match="schema: unknown schema 'Log'"):
        decode_control(data, TO_NODE)
    ctrl = encode_control(NodeCommand(id=1, name="capture"), source="launcher", pub_id=1, seq=0)
    with pytest.raises(DecodeError, match="schema: unknown schema 'NodeCommand'"):
        decode(ctrl)  # a data port never decodes a control message
    with pytest.raises(DecodeError, match="NodeCommand is not accepted here"):
        decode_control(ctrl, TO_LAUNCHER)  # a node's command is not something the launcher receives
    with pytest.raises(DecodeError, match="topic: expected 'query'"):
        decode_control(encode_control(Query(op="nodes"), source="c", pub_id=1, seq=0), (Query,), topic="query")
    assert "NodeHello" not in registered_schemas() and "NodeHello" in registered_schemas("control")


def test_bad_fields_are_named():
    frames = encode_control(NodeHello(name="cam0", pid=1, token="t", endpoints={"reliable": "ipc://x"}),
                            source="cam0", pub_id=1, seq=0)
    import msgpack
    header = msgpack.unpackb(frames[1])
    header["body"]["pid"] = "one"
    with pytest.raises(DecodeError, match=r"body\.pid: expected int, got str"):
        decode_control([frames[0], msgpack.packb(header)], TO_LAUNCHER)
    header["body"]["pid"] = 1
    header["version"] = 2
    with pytest.raises(DecodeError, match="NodeHello version 2 not supported"):
        decode_control([frames[0], msgpack.packb(header)], TO_LAUNCHER)


def test_plain_makes_results_travel():
    class Odd:
        def __str__(self):
            return "odd"
    assert plain({1: (Odd(), {2, 2}), "x": None}) == {"1": ["odd", [2]], "x": None}
    reply = QueryReply(ok=True, result=plain({"path": Odd()}))
    assert decode_control(encode_control(reply, source="l", pub_id=1, seq=0, topic="query"), (QueryReply,),
                          topic="query")[0].result == {"path": "odd"}
