"""A node fed 10,000 broken messages over a real socket counts each one and keeps working."""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import zmq

from lightstage.messages.wire import decode
from lightstage.nodes.runtime.wiring import PubWiring, SubWiring, Wiring, parse_join
from tests.conftest import ROOT
from tests.messages.corrupt import corrupted, valid_frames


def test_garbage_is_counted_and_the_node_survives(tmp_path):
    ctx = zmq.Context()
    pub = ctx.socket(zmq.XPUB)
    pub.setsockopt(zmq.XPUB_NODROP, 1)
    pub.setsockopt(zmq.SNDHWM, 0)
    pub_ep = f"ipc://{tmp_path}/fuzz.pub"
    pub.bind(pub_ep)
    summary = tmp_path / "sink.json"
    wiring = Wiring(name="sink", type="counting_sink", namespace="",
                    params={"summary_path": str(summary), "stats_period_s": 0.2, "verify": False},
                    bind={"reliable": f"ipc://{tmp_path}/sink.r", "lossy": f"ipc://{tmp_path}/sink.l"},
                    publications=[PubWiring("log", "sink/log", "Log"), PubWiring("stats", "sink/stats", "Stats")],
                    subscriptions=[SubWiring("frames", ["frames"], "reliable", {"fuzz": pub_ep})])
    wpath = tmp_path / "wiring.json"
    wpath.write_text(wiring.to_json())
    stats = ctx.socket(zmq.SUB)
    stats.subscribe(b"sink/stats")
    stats.connect(wiring.bind["lossy"])
    proc = subprocess.Popen([sys.executable, "-m", "lightstage.nodes.counting_sink", "--wiring", str(wpath)], cwd=ROOT,
                            stderr=subprocess.PIPE, text=True)
    try:
        # Wait for the sink's join marker: its subscription has reached us.
        assert pub.poll(20000), "sink never subscribed"
        while True:
            joined = parse_join(pub.recv())
            if joined and joined[0]:
                break
        rng = np.random.default_rng(2024)
        n_bad, n_good, seq = 10_000, 50, 0
        for i in range(n_bad + n_good):
            if i % 201 == 0 and seq < n_good:
                pub.send_multipart(valid_frames(seq))
                seq += 1
            else:
                pub.send_multipart(corrupted(rng))
        while seq < n_good:
            pub.send_multipart(valid_frames(seq))
            seq += 1
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            if stats.poll(500):
                msg, _ = decode(stats.recv_multipart())
                errors = msg.topics.get("frames", {}).get("decode_errors", 0) + \
                    msg.topics.get("<frames>", {}).get("decode_errors", 0)
                if msg.topics.get("frames", {}).get("in_msgs") == n_good and errors == n_bad:
                    break
        assert proc.poll() is None, "the node died on bad input"
        proc.send_signal(signal.SIGINT)
        assert proc.wait(5) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        pub.close(); stats.close(); ctx.term()
    s = json.loads(summary.read_text())
    frames = s["topics"]["frames"]
    assert s["count"] == n_good and s["unique_steps"] == n_good, s
    assert frames["decode_errors"] + s["topics"].get("<frames>", {}).get("decode_errors", 0) == n_bad, s["topics"]
    assert frames["drops"] == 0
    stderr = proc.stderr.read()
    assert "node.decode_error" in stderr
    assert stderr.count("node.decode_error") < 200, "decode errors must be rate-limited in the log"
