"""10,000 hostile messages at a running launcher's control channel, 10,000 at its query socket.

Every message is one that must be refused: a control message of every type with a guessed token, or a mutation of
one (wrong types, missing or extra keys, broken msgpack, odd framing), or a query with an unknown op, bad
arguments, or broken framing. The launcher must refuse and count each one, answer every REQ, and keep the graph
working.
"""

from __future__ import annotations

import time

import msgpack
import numpy as np
import zmq

from lightstage.messages.control import (BindFailed, CommandReply, NodeBye, NodeHello, NodeReady, Query, encode_control)
from tests.adversarial.registry import case
from tests.conftest import ROOT
from lightstage.tools.verbs.capture import capture

N = 10_000
NODES = ["lights", "cam0", "separator", "roughness", "nobody", ""]


def control_message(rng) -> list[bytes]:
    name = NODES[int(rng.integers(len(NODES)))]
    token = bytes(rng.integers(48, 58, 32, dtype=np.uint8)).decode()
    kinds = [NodeHello(name=name, pid=int(rng.integers(1, 1 << 22)), token=token, endpoints={"reliable": "x"}),
             NodeReady(name=name, token=token),
             CommandReply(name=name, token=token, id=int(rng.integers(0, 10)), ok=True, result={"a": 1}),
             NodeBye(name=name, token=token, reason="x"),
             BindFailed(name=name, token=token, endpoint="tcp://x", error="taken")]
    frames = [bytes(memoryview(f)) for f in encode_control(kinds[int(rng.integers(len(kinds)))], source=name,
                                                           pub_id=int(rng.integers(1, 1 << 40)), seq=0)]
    return mutate(frames, rng)


def mutate(frames: list[bytes], rng, body_keys=None) -> list[bytes]:
    """Nothing, or one mutation of a message that must be refused either way (a guessed token, a bad query);
    ``body_keys``: the only body fields a mutation may change (a query's args could turn into valid ones)."""
    header = msgpack.unpackb(frames[1], raw=False)
    choice = int(rng.integers(9))
    if choice == 1:
        del header[sorted(header)[int(rng.integers(len(header)))]]
    elif choice == 2 and header["body"]:
        keys = sorted(body_keys or header["body"])
        k = keys[int(rng.integers(len(keys)))]
        header["body"][k] = [[1, 2], None, 3.5, "s", {"x": [1]}][int(rng.integers(5))]
    elif choice == 3:
        header["version"] = int(rng.integers(2, 99))
    elif choice == 4:
        return [frames[0], rng.integers(0, 256, int(rng.integers(0, 80)), dtype=np.uint8).tobytes()]
    elif choice == 5:
        return [frames[0], frames[1][: int(rng.integers(0, len(frames[1])))]]
    elif choice == 6:
        return [b"\xff\xfe" + frames[0], frames[1]]
    elif choice == 7:
        return frames[:1]
    elif choice == 8:
        return [*frames, b"extra"]
    return [frames[0], msgpack.packb(header)]


BAD_QUERIES = [
    ("nope", {}), ("", {}), ("logs", {"last": "many"}), ("logs", {"last": -1}), ("logs", {"last": True}),
    ("topic_info", {"topic": "no/such"}), ("topic_info", {}), ("command", {}), ("command", {"node": 3, "name": "x"}),
    ("command", {"node": "nobody", "name": "status"}), ("command", {"node": "lights", "name": "status",
                                                                     "node_timeout_s": "soon"}),
    ("command", {"node": "lights", "name": "status", "args": [1]}), ("admit", {"users": "all"}),
    ("admit", {"users": {"x": "short"}}), ("admit", {}),
]


def query_message(rng) -> list[bytes]:
    op, args = BAD_QUERIES[int(rng.integers(len(BAD_QUERIES)))]
    frames = [bytes(memoryview(f)) for f in encode_control(Query(op=op, args=args), source="fuzz", pub_id=1, seq=0,
                                                           topic="query")]
    choice = int(rng.integers(4))
    if choice == 1:
        return mutate(frames, rng, body_keys=("op",))
    if choice == 2:
        return [b"control", frames[1]]  # the control topic on the query socket
    return frames


@case("fuzzing", f"{N} control messages at the launcher's control channel: every message type with a guessed token, "
      "and mutations of them (types, keys, versions, broken msgpack, framing)", f"all {N} refused and counted "
      "(`control_errors` = N); the graph's nodes stay connected and a session completes afterwards")
def test_fuzz_control_channel(launch, tmp_path):
    la = launch(ROOT / "launch" / "sim_capture.yaml", "resolution:=32", f"output_dir:={tmp_path / 'maps'}")
    client = la.wait_ready(60)
    rng = np.random.default_rng(11)
    ctx = zmq.Context()
    s = ctx.socket(zmq.DEALER)
    s.setsockopt(zmq.SNDHWM, 0)
    s.connect(client.info["query"].rsplit("/", 1)[0] + "/control")
    for _ in range(N):
        s.send_multipart(control_message(rng))
    deadline = time.monotonic() + 60
    while client.request("graph")["control_errors"] < N and time.monotonic() < deadline:
        time.sleep(0.2)
    s.close(linger=0)
    ctx.term()
    assert client.request("graph")["control_errors"] == N
    assert capture(client, maps=True, timeout_s=60)["status"] == "complete"
    assert la.proc.poll() is None and "Traceback" not in la.output


@case("fuzzing", f"{N} queries at the launcher's query socket: unknown ops, bad arguments, mutated headers, the "
      "wrong topic", f"every REQ answered (`ok: false` with the reason), all {N} counted (`query_errors` = N); "
      "the launcher keeps running")
def test_fuzz_query_socket(launch, tmp_path):
    la = launch(ROOT / "launch" / "sim_capture.yaml", "resolution:=32", f"output_dir:={tmp_path / 'maps'}")
    client = la.wait_ready(60)
    rng = np.random.default_rng(12)
    ctx = zmq.Context()
    s = ctx.socket(zmq.REQ)
    s.connect(client.info["query"])
    answered = 0
    for _ in range(N):
        s.send_multipart(query_message(rng))
        assert s.poll(10_000), "the launcher did not answer"
        topic, raw = s.recv_multipart()
        reply = msgpack.unpackb(raw, raw=False)
        assert reply["schema"] == "QueryReply" and reply["body"]["ok"] is False and reply["body"]["error"]
        answered += 1
    s.close(linger=0)
    ctx.term()
    assert answered == N
    assert client.request("graph")["query_errors"] == N
    assert la.proc.poll() is None and "Traceback" not in la.output
