"""A publisher confirms each subscriber's join to that subscriber alone (nodes/runtime/transport.py), on real
sockets: what a respawned node waits for before it says it is ready (the process-level test is in
test_graph.py)."""

from __future__ import annotations

import subprocess
import sys
import time

import zmq

from lightstage.messages.types import Log
from lightstage.messages.wire import decode, encode
from lightstage.nodes.runtime.transport import Counters, Publisher, SeqTracker, Subscription
from lightstage.nodes.runtime.wiring import PubWiring, SubWiring, Wiring, join_topic
from tests.conftest import ROOT


def log(text):
    return Log(level="info", event="e", text=text, fields={})


def publisher(ctx, tmp_path, hwm=100):
    pub = Publisher(ctx, {"reliable": f"ipc://{tmp_path}/p.r", "lossy": f"ipc://{tmp_path}/p.l"}, source="pub",
                    pub_id=1, hwm=hwm, counters=Counters())
    for topic in ("t", "t2"):  # "t" a prefix of "t2": a confirmation of one must not pass for the other
        pub.add_topic(topic, "Log", [])
    return pub


def subscription(ctx, pub, name, topics, hwm=100):
    return Subscription(ctx, SubWiring("in", topics, "reliable", publishers={"pub": pub.endpoints["reliable"]},
                                       confirms={t: ["pub"] for t in topics}),
                        subscriber=name, hwm=hwm, counters=Counters(), tracker=SeqTracker())


def until(cond, pub, subs, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    got = {id(s): [] for s in subs}
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        pub.service_joins()
        for s in subs:
            got[id(s)] += s.receive(lambda *a: None)
        time.sleep(0.01)
    return got


def test_a_join_is_confirmed_to_its_subscriber_alone_once_the_publisher_has_read_it(tmp_path):
    ctx = zmq.Context()
    try:
        pub = publisher(ctx, tmp_path)
        # "sink" a prefix of "sink2": its marker must not catch the other's confirmation
        a, b = subscription(ctx, pub, "sink", ["t"]), subscription(ctx, pub, "sink2", ["t", "t2"])
        spy = ctx.socket(zmq.SUB)  # sees every frame sent to a "sink" marker, confirmations included
        spy.subscribe(join_topic("sink", "t"))
        spy.connect(pub.endpoints["reliable"])
        time.sleep(0.3)  # connected, subscriptions sent; the publisher has not read them
        for s in (a, b):
            s.receive(lambda *a: None)
        assert a.unconfirmed == {("pub", "t")} and b.unconfirmed == {("pub", "t"), ("pub", "t2")}
        until(lambda: not a.unconfirmed and not b.unconfirmed, pub, [a, b])
        time.sleep(0.1)
        seen = []
        while spy.poll(100):
            seen.append(spy.recv_multipart())
        # the spy shares "sink"'s marker: it gets the confirmations of both joins with that marker (its own and
        # the subscription's), none of sink2's
        assert seen == [[join_topic("sink", "t"), b"pub"]] * 2
        pub.publish("t", log("after"), should_stop=lambda: False, join_timeout_s=1.0, on_join_timeout=print)
        got = until(lambda: a.counters["t"].in_msgs and b.counters["t"].in_msgs, pub, [a, b])
        assert [m.text for m, _ in got[id(a)]] == ["after"] and [m.text for m, _ in got[id(b)]] == ["after"]
        for s in (a, b):  # a confirmation is no message: not counted, not refused, no gap
            c = s.counters["t"]
            assert (c.in_msgs, c.decode_errors, c.foreign, c.drops) == (1, 0, 0, 0)
            assert "<in>" not in s.counters
    finally:
        ctx.destroy(0)


def test_a_publisher_sees_a_subscribers_topics_before_its_join_markers_and_again_after_it_restarts(tmp_path):
    """A marker confirms the subscriptions before it. ZeroMQ hands a connection the subscriptions made before it
    in byte order, and hands them all again when the publisher restarts (the SUB reconnects): with markers that
    began with NUL, a restarted publisher saw the markers first and could confirm a join whose topics it did not
    have yet; they now begin with the highest byte (wiring.JOIN_PREFIX)."""
    ctx = zmq.Context()
    try:
        def xpub():
            x = ctx.socket(zmq.XPUB)
            x.setsockopt(zmq.XPUB_VERBOSE, 1)
            x.bind(f"ipc://{tmp_path}/x")
            return x

        def subscriptions(x, sub):
            seen = []
            deadline = time.monotonic() + 10
            while len(seen) < 4 and time.monotonic() < deadline:
                sub.socket.poll(10)  # the SUB's own socket reconnects when it is used, as a node's loop does
                while len(seen) < 4 and x.poll(10):
                    seen.append(x.recv())
            return seen

        markers = [b"\1" + join_topic("me", t) for t in ("a", "b")]
        x = xpub()
        sub = Subscription(ctx, SubWiring("in", ["b", "a"], "reliable", publishers={"p": f"ipc://{tmp_path}/x"}),
                           subscriber="me", hwm=10, counters=Counters(), tracker=SeqTracker())
        first = subscriptions(x, sub)
        assert sorted(first[:2]) == [b"\1a", b"\1b"] and sorted(first[2:]) == markers, first
        x.close(0)
        time.sleep(0.2)
        x = xpub()  # the publisher restarted at its endpoint
        again = subscriptions(x, sub)
        assert again[:2] == [b"\1a", b"\1b"] and again[2:] == markers, again
        sub.close()
    finally:
        ctx.destroy(0)


def test_a_confirmation_that_finds_the_queue_full_is_sent_once_there_is_room(tmp_path):
    ctx = zmq.Context()
    try:
        pub = publisher(ctx, tmp_path, hwm=4)
        sub = subscription(ctx, pub, "sink", ["t"], hwm=4)
        until(lambda: not sub.unconfirmed, pub, [sub])
        frames = encode("t", log("x" * 1000), seq=0, source="pub", pub_id=1)
        sent, last_sent = 0, time.monotonic()
        while time.monotonic() - last_sent < 0.5:  # fill the pipe and the socket buffers: the subscriber does not
            try:                                   # read (full once nothing has gone for half a second)
                pub.reliable.send_multipart(frames, flags=zmq.NOBLOCK)
                sent, last_sent = sent + 1, time.monotonic()
            except zmq.Again:
                time.sleep(0.01)
        # it joins a second topic of this publisher while its queue is full
        sub.unconfirmed.add(("pub", "t2"))
        sub.socket.subscribe(join_topic("sink", "t2"))
        deadline = time.monotonic() + 5
        while not pub.unsent_confirmations:
            assert time.monotonic() < deadline, "the second join never reached the publisher"
            pub.service_joins()
            time.sleep(0.01)
        until(lambda: not sub.unconfirmed, pub, [sub])  # it reads, room is made, the confirmation goes
        assert not pub.unsent_confirmations and sent > 0
    finally:
        ctx.destroy(0)


def test_a_publisher_that_never_confirms_is_named_and_the_node_becomes_ready_anyway(tmp_path):
    """A raw XPUB (no lightstage publisher: it never confirms) wired to a node started by hand: after
    ``join_timeout_s`` the node says so, naming it, and stops waiting for it (not before: it did wait)."""
    ctx = zmq.Context()
    pub = ctx.socket(zmq.XPUB)
    pub_ep = f"ipc://{tmp_path}/raw.pub"
    pub.bind(pub_ep)
    wiring = Wiring(name="sink", type="counting_sink", namespace="",
                    params={"stats_period_s": 0.2, "join_timeout_s": 1.0, "verify": False},
                    bind={"reliable": f"ipc://{tmp_path}/sink.r", "lossy": f"ipc://{tmp_path}/sink.l"},
                    publications=[PubWiring("log", "sink/log", "Log"), PubWiring("stats", "sink/stats", "Stats")],
                    subscriptions=[SubWiring("frames", ["frames"], "reliable", {"raw": pub_ep},
                                             confirms={"frames": ["raw"]})])
    wpath = tmp_path / "wiring.json"
    wpath.write_text(wiring.to_json())
    logs = ctx.socket(zmq.SUB)
    logs.subscribe(b"sink/log")
    logs.connect(wiring.bind["lossy"])
    proc = subprocess.Popen([sys.executable, "-m", "lightstage.nodes.counting_sink", "--wiring", str(wpath)],
                            cwd=ROOT, stderr=subprocess.DEVNULL)
    try:
        t0, said = time.monotonic(), None
        while said is None and time.monotonic() - t0 < 20:
            if logs.poll(200):
                msg, _ = decode(logs.recv_multipart())
                if msg.event == "node.join_unconfirmed":
                    said = (msg, time.monotonic() - t0)
        assert said is not None, "the node never said which publisher did not confirm"
        msg, after_s = said
        assert "raw (frames)" in msg.text and msg.level == "error", msg
        assert after_s >= 0.5  # not at once: it waited (1 s from its own start, which the import precedes)
    finally:
        proc.terminate()
        proc.wait(10)
        ctx.destroy(0)


def test_a_subscriber_or_publisher_gone_for_good_is_not_waited_for(tmp_path):
    """``PeerGone``'s effect on the transport: a topic waiting for two subscribers' joins opens once the one that
    will never join is forgotten (with it only joined: still closed), and a subscription stops waiting for the
    confirmation of a publisher that ended (the other's it still waits for)."""
    ctx = zmq.Context()
    try:
        pub = Publisher(ctx, {"reliable": f"ipc://{tmp_path}/p.r", "lossy": f"ipc://{tmp_path}/p.l"}, source="pub",
                        pub_id=1, hwm=100, counters=Counters())
        pub.add_topic("t", "Log", ["sink", "gone"])
        sink = subscription(ctx, pub, "sink", ["t"])
        until(lambda: "sink" in pub.topics["t"].joined, pub, [sink])
        assert pub.missing_joins("t") == {"gone"}
        pub.forget_subscriber("other")  # a node not wired to the topic changes nothing
        assert pub.missing_joins("t") == {"gone"}
        pub.forget_subscriber("gone")
        assert pub.missing_joins("t") == set() and pub.topics["t"].gate_open

        two = Subscription(ctx, SubWiring("in", ["t"], "reliable", publishers={"pub": pub.endpoints["reliable"]},
                                          confirms={"t": ["pub", "gone"]}),
                           subscriber="two", hwm=100, counters=Counters(), tracker=SeqTracker())
        assert two.unconfirmed == {("pub", "t"), ("gone", "t")}
        two.forget_publisher("gone")
        assert two.unconfirmed == {("pub", "t")}
        for s in (sink, two):
            s.close()
        pub.close(0)
    finally:
        ctx.term()
