"""A node process freezes what it holds once it has settled, so that Python's full garbage collections (which
walk every object: 30-50 ms in a node with ~45 000, a capture step's stall) walk only what it made since; its
Stats say so, with every collection's pause."""

import signal
import subprocess
import sys
import time

import zmq

from lightstage.messages.wire import decode
from lightstage.nodes.runtime.wiring import PubWiring, Wiring
from tests.conftest import ROOT


def test_a_node_freezes_its_settled_heap_and_reports_its_collections(tmp_path):
    wiring = Wiring(name="sink", type="counting_sink", namespace="",
                    params={"summary_path": str(tmp_path / "sink.json"), "stats_period_s": 0.2, "verify": False},
                    bind={"reliable": f"ipc://{tmp_path}/sink.r", "lossy": f"ipc://{tmp_path}/sink.l"},
                    publications=[PubWiring("log", "sink/log", "Log"), PubWiring("stats", "sink/stats", "Stats")],
                    subscriptions=[])
    wpath = tmp_path / "wiring.json"
    wpath.write_text(wiring.to_json())
    ctx = zmq.Context()
    stats = ctx.socket(zmq.SUB)
    stats.subscribe(b"sink/stats")
    stats.connect(wiring.bind["lossy"])
    proc = subprocess.Popen([sys.executable, "-m", "lightstage.nodes.counting_sink", "--wiring", str(wpath)], cwd=ROOT,
                            stderr=subprocess.PIPE, text=True)
    seen = []
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and len(seen) < 3:
            if stats.poll(500):
                msg, _ = decode(stats.recv_multipart())
                seen.append(msg.extra["gc"])
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        stats.close()
        ctx.term()
    assert len(seen) == 3, "no Stats from the node"
    gc_stats = seen[-1]
    # the node's imports (numpy, pyzmq, msgpack, the runtime: >10 000 objects) are frozen, not walked again
    assert gc_stats["frozen"] > 10_000, gc_stats
    # settled after on_start and once the graph was ready (a node on its own is ready at once); the collections
    # Python started by itself are counted apart, per generation, with the longest pause
    assert gc_stats["settles"] >= 2, gc_stats
    assert len(gc_stats["collections"]) == 3 and gc_stats["longest_pause_ms"] >= 0, gc_stats
    assert 0 <= gc_stats["pauses_over_5_ms"] <= sum(gc_stats["collections"]), gc_stats
    assert all(a["frozen"] <= b["frozen"] for a, b in zip(seen, seen[1:]))


def test_gc_pauses_counts_each_collection_by_generation_but_not_the_runners_own():
    import gc

    from lightstage.nodes.runtime.node import GcPauses

    pauses = GcPauses()
    gc.callbacks.append(pauses.observe)
    try:
        gc.collect(0)
        gc.collect(2)
        pauses.settling = True  # the runner's collection to settle the heap
        gc.collect()
        pauses.settling = False
    finally:
        gc.callbacks.remove(pauses.observe)
    summary = pauses.summary()
    # (>= 1: Python may start a young collection of its own in between; a full one here is all but impossible)
    assert summary["collections"][0] >= 1 and summary["collections"][2] == 1, summary
    assert summary["longest_pause_ms"] > 0 and summary["pauses_over_5_ms"] <= 2
