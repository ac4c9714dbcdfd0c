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


def burst(tmp_path, topics, messages):
    """A latest-mode subscription of ``topics`` on a real socket: once it has joined (a probe arrived), the
    (topic, message) pairs are sent at once; returns what one receive() hands over, and the counters."""
    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    endpoint = f"ipc://{tmp_path}/pub"
    pub.bind(endpoint)
    counters = Counters()
    sub = Subscription(ctx, SubWiring("topics", topics, "latest", publishers={"src": endpoint}),
                       subscriber="console", hwm=100, counters=counters, tracker=SeqTracker())
    pid = new_pub_id()
    seq = 0

    def send(topic, msg):
        nonlocal seq
        pub.send_multipart(encode(topic, msg, seq=seq, source="src", pub_id=pid))
        seq += 1

    try:
        deadline = time.monotonic() + 20
        while not sub.receive(lambda *a: None):  # the slow joiner: until a probe arrives, however loaded
            assert time.monotonic() < deadline, "the subscription never joined"
            send(*messages[0])
            time.sleep(0.05)
        time.sleep(0.1)
        sub.receive(lambda *a: None)  # the probes still on their way
        for topic in topics:
            counters[topic].superseded = 0
        for topic, msg in messages:
            send(topic, msg)
        assert sub.socket.poll(20_000), "nothing arrived"
        time.sleep(0.3)  # all of them queued at the socket before one receive()
        return sub.receive(lambda *a: None), counters
    finally:
        sub.close()
        pub.close(0)
        ctx.term()


def log(text):
    return Log(level="info", event="e", text=text, fields={})


def notice(camera, step):
    return FrameNotice(camera=camera, step=step, pattern="x", polarization="cross", status="ok", detail="",
                       frame_seq=step)


def test_each_topic_keeps_its_newest_message(tmp_path):
    got, counters = burst(tmp_path, ["a/log", "b/log"], [("a/log", log("only a")), ("b/log", log("b 1")),
                                                           ("b/log", log("b 2")), ("b/log", log("b 3"))])
    assert [(m.topic, msg.text) for msg, m in got] == [("a/log", "only a"), ("b/log", "b 3")]
    assert counters["b/log"].superseded == 2 and counters["a/log"].superseded == 0


def test_each_camera_of_a_shared_topic_keeps_its_newest_message(tmp_path):
    got, counters = burst(tmp_path, ["notices"], [("notices", notice("cam0", 5)), ("notices", notice("cam1", 4)),
                                                  ("notices", notice("cam1", 5)), ("notices", notice("cam2", 5))])
    assert [(msg.camera, msg.step) for msg, _ in got] == [("cam0", 5), ("cam1", 5), ("cam2", 5)]
    assert counters["notices"].superseded == 1
