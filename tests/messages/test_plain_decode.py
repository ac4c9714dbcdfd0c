"""The documented contracts, followed with nothing but zmq, msgpack and numpy (no project code on the wire side)."""

import json

import msgpack
import numpy as np
import zmq

from tests.runtime.test_cli_introspection import GRAPH, cli


def test_plain_msgpack_numpy_decode_of_a_published_frame(launch):
    """Follow messages/README.md with nothing but zmq, msgpack and numpy."""
    la = launch(GRAPH)
    la.wait_ready()
    endpoint = json.loads(cli("topic", "list", "--json"))
    endpoint = next(t for t in endpoint if t["name"] == "frames")["publishers"][0]["endpoints"]["lossy"]
    ctx = zmq.Context()
    sub = ctx.socket(zmq.SUB)
    sub.subscribe(b"frames")
    sub.connect(endpoint)
    assert sub.poll(10000)
    topic, header_raw, *buffers = sub.recv_multipart()
    sub.close(); ctx.term()
    header = msgpack.unpackb(header_raw, raw=False)
    assert topic == b"frames"
    assert set(header) == {"schema", "version", "seq", "capture_ns", "publish_ns", "source", "pub_id",
                           "session", "body", "buffers"}
    assert (header["schema"], header["version"], header["source"]) == ("Frame", 2, "src")
    assert len(buffers) == len(header["buffers"]) == 1
    desc = header["buffers"][0]
    assert desc["field"] == "image"
    img = np.frombuffer(buffers[0], dtype=np.dtype(desc["dtype"])).reshape(desc["shape"])
    rows, cols = np.mgrid[0:48, 0:64]
    assert np.array_equal(img, (rows * 7 + cols) % 251)
    assert header["body"]["camera"] == "src" and len(header["body"]["intrinsics"]) == 9


def test_plain_query_of_the_launcher_follows_control_md(launch, run_dir):
    """messages/CONTROL.md's example, as written: a REQ socket, a Query header, a QueryReply back."""
    la = launch(GRAPH)
    la.wait_ready()
    (entry,) = [p for p in run_dir.glob("lightstage-*/*/graph.json")]
    info = json.loads(entry.read_text())
    ctx = zmq.Context()
    req = ctx.socket(zmq.REQ)
    req.setsockopt(zmq.LINGER, 0)
    req.connect(info["query"])
    try:
        def ask(op, args):
            header = {"schema": "Query", "version": 1, "seq": 0, "capture_ns": 0, "publish_ns": 0, "source": "me",
                      "pub_id": 1, "session": "", "body": {"op": op, "args": args}, "buffers": []}
            req.send_multipart([b"query", msgpack.packb(header)])
            assert req.poll(10000)
            topic, raw = req.recv_multipart()
            reply = msgpack.unpackb(raw, raw=False)
            assert topic == b"query" and (reply["schema"], reply["version"]) == ("QueryReply", 1)
            return reply["body"]

        nodes = ask("nodes", {})
        assert nodes["ok"] and {n["name"] for n in nodes["result"]} == {"src", "sink"}
        bad = ask("no_such_op", {})
        assert not bad["ok"] and "unknown query 'no_such_op'" in bad["error"]
        # an argument of the wrong type is an error naming it, not a crash of the launcher
        logs = ask("logs", {"last": "many"})
        assert not logs["ok"] and "'last' must be an int" in logs["error"]
        assert ask("graph", {})["result"]["query_errors"] == 2
    finally:
        req.close()
        ctx.term()
