"""A latest-mode port of several topics keeps each topic's (and camera's) newest message
(nodes/runtime/transport.py).

Before, the newest message of *any* topic superseded the rest: a console subscribing to the lights'
session, state and end on one port lost the SessionStart to the LightState right behind it; and of a topic
several cameras share (``separated``, ``maps``), one camera's message superseded another camera's (seen in
the console's test: the validation photograph of cam0 lost in a burst).
"""

import time

import zmq

from lightstage.messages.types import FrameNotice, Log
from lightstage.messages.wire import encode, new_pub_id
from lightstage.nodes.runtime.transport import Counters, SeqTracker, Subscription
from lightstage.nodes.runtime.wiring import SubWiring


def test_each_topic_keeps_its_newest_message(tmp_path):
    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    endpoint = f"ipc://{tmp_path}/pub"
    pub.bind(endpoint)
    counters = Counters()
    sub = Subscription(ctx, SubWiring("topics", ["a/log", "b/log"], "latest", publishers={"src": endpoint}),
                       subscriber="console", hwm=100, counters=counters, tracker=SeqTracker())
    pid = new_pub_id()
    seq = 0

    def send(topic, text):
        nonlocal seq
        pub.send_multipart(encode(topic, Log(level="info", event="e", text=text, fields={}, capture_ns=seq),
                                  seq=seq, source="src", pub_id=pid))
        seq += 1

    deadline = time.monotonic() + 20
    while not sub.receive(lambda *a: None):  # the slow joiner: until a probe arrives, however loaded the machine
        assert time.monotonic() < deadline, "the subscription never joined"
        send("a/log", "probe")
        time.sleep(0.05)
    time.sleep(0.1)
    sub.receive(lambda *a: None)  # the probes still on their way
    counters["a/log"].superseded = 0
    for topic, text in [("a/log", "only a"), ("b/log", "b 1"), ("b/log", "b 2"), ("b/log", "b 3")]:
        send(topic, text)
    assert sub.socket.poll(20_000), "nothing arrived"
    time.sleep(0.3)  # all four queued at the socket before one receive()
    got = sub.receive(lambda *a: None)
    assert [(m.topic, msg.text) for msg, m in got] == [("a/log", "only a"), ("b/log", "b 3")]
    assert counters["b/log"].superseded == 2 and counters["a/log"].superseded == 0
    sub.close()
    pub.close(0)
    ctx.term()


def test_each_camera_of_a_shared_topic_keeps_its_newest_message(tmp_path):
    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    endpoint = f"ipc://{tmp_path}/pub"
    pub.bind(endpoint)
    counters = Counters()
    sub = Subscription(ctx, SubWiring("topics", ["notices"], "latest", publishers={"src": endpoint}),
                       subscriber="console", hwm=100, counters=counters, tracker=SeqTracker())
    pid = new_pub_id()
    seq = 0

    def send(camera, step):
        nonlocal seq
        pub.send_multipart(encode("notices", FrameNotice(camera=camera, step=step, pattern="x", polarization="cross",
                                                         status="ok", detail="", frame_seq=step, capture_ns=seq),
                                  seq=seq, source="src", pub_id=pid))
        seq += 1

    deadline = time.monotonic() + 20
    while not sub.receive(lambda *a: None):
        assert time.monotonic() < deadline, "the subscription never joined"
        send("probe", -1)
        time.sleep(0.05)
    time.sleep(0.1)
    sub.receive(lambda *a: None)
    counters["notices"].superseded = 0
    for camera, step in [("cam0", 5), ("cam1", 4), ("cam1", 5), ("cam2", 5)]:
        send(camera, step)
    assert sub.socket.poll(20_000), "nothing arrived"
    time.sleep(0.3)
    got = sub.receive(lambda *a: None)
    assert [(msg.camera, msg.step) for msg, _ in got] == [("cam0", 5), ("cam1", 5), ("cam2", 5)]
    assert counters["notices"].superseded == 1
    sub.close()
    pub.close(0)
    ctx.term()
