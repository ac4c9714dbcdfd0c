"""Transport benchmark: the runtime's reliable delivery against raw pyzmq PUSH/PULL.

    python -m tools.bench.transport [--frames N] [--repeats R]

For each frame size (1080p RGB8, 12 MP mono16) it runs, alternately and in
the same run, (a) a launched graph ``synthetic_source -> counting_sink`` in
reliable mode and (b) two bare processes sending the same buffers over an
ipc PUSH/PULL pair with ``copy=False``. Throughput is measured at the
receiver from the first to the last message. Prints each repeat (both
throughputs side by side and their ratio), then per size the medians and the
ratio of the medians (the figure the README quotes, so its numbers agree with
each other), then one JSON line. Target: ratio of medians >= 0.9 for both
sizes, zero drops.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import zmq

TARGET = 0.9  # of raw pyzmq's throughput

SIZES = {
    "1080p_rgb8": dict(width=1920, height=1080, channels=3, dtype="u1"),
    "12mp_mono16": dict(width=4000, height=3000, channels=1, dtype="u2"),
}


def _raw_receiver(endpoint: str, count: int, out: mp.Queue, curve: tuple | None = None) -> None:
    ctx = zmq.Context()
    s = ctx.socket(zmq.PULL)
    s.setsockopt(zmq.RCVHWM, 8)
    if curve is not None:  # the receiver is the CURVE server: its secret key; clients must know its public one
        s.curve_server = True
        s.curve_publickey, s.curve_secretkey = curve[0], curve[1]
    s.bind(endpoint)
    out.put("bound")
    first = last = None
    total = 0
    for _ in range(count):
        frames = s.recv_multipart(copy=False)
        arr = np.frombuffer(frames[-1].buffer, dtype=np.uint8)  # same view the runtime makes
        total += sum(len(f.buffer) for f in frames)
        last = time.perf_counter()
        first = first or last
        del arr
    out.put({"count": count, "bytes": total, "elapsed_s": last - first})
    s.close()
    ctx.term()


def _raw_sender(endpoint: str, count: int, size: dict, curve: tuple | None = None) -> None:
    from lightstage.nodes.synthetic_source.__main__ import synthetic_image
    img = synthetic_image(size["width"], size["height"], size["channels"], size["dtype"])
    ctx = zmq.Context()
    s = ctx.socket(zmq.PUSH)
    s.setsockopt(zmq.SNDHWM, 8)
    if curve is not None:
        s.curve_serverkey = curve[0]
        s.curve_publickey, s.curve_secretkey = zmq.curve_keypair()
    s.connect(endpoint)
    header = b"x" * 400  # about the size of a Frame header
    for i in range(count):
        s.send_multipart([b"frames", header, img], copy=False)
    s.setsockopt(zmq.LINGER, 5000)
    s.close()
    ctx.term()


def run_raw(size: dict, count: int, endpoint: str = "", curve: tuple | None = None) -> dict:
    with tempfile.TemporaryDirectory() as d:
        endpoint = endpoint or f"ipc://{d}/raw"
        q: mp.Queue = mp.Queue()
        rx = mp.Process(target=_raw_receiver, args=(endpoint, count, q, curve))
        rx.start()
        assert q.get(timeout=10) == "bound"
        tx = mp.Process(target=_raw_sender, args=(endpoint, count, size, curve))
        tx.start()
        res = q.get(timeout=300)
        tx.join(30)
        rx.join(30)
    res["drops"] = 0  # PUSH/PULL blocks, it cannot drop
    return res


def run_runtime(size: dict, count: int, transport: str = "ipc") -> dict:
    with tempfile.TemporaryDirectory() as d:
        summary = Path(d) / "sink.json"
        launch = Path(d) / "bench.yaml"
        launch.write_text(json.dumps({"transport": transport, "nodes": [
            {"name": "src", "type": "synthetic_source",
             "params": {**size, "count": count, "exit_when_done": False}},
            {"name": "sink", "type": "counting_sink", "required": True,
             "params": {"summary_path": str(summary), "exit_after": count, "verify": False},
             "remap": {"frames": "/frames"}}]}))
        proc = subprocess.run([sys.executable, "-m", "lightstage.tools.cli", "launch", str(launch)],
                              capture_output=True, text=True, timeout=600)
        if proc.returncode != 0 or not summary.exists():
            raise RuntimeError(f"runtime run failed:\n{proc.stderr[-3000:]}")
        res = json.loads(summary.read_text())
    drops = sum(t["drops"] for t in res["topics"].values())
    return {"count": res["count"], "bytes": res["bytes"], "elapsed_s": res["elapsed_s"], "drops": drops}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=0, help="frames per run (default: about 1.5 GB per run)")
    ap.add_argument("--repeats", type=int, default=9, help="alternating runs of each (the machine is noisy)")
    ap.add_argument("--curve", action="store_true", help="also: CURVE-encrypted against plain tcp, 24 MB frames")
    args = ap.parse_args(argv)
    result = {"benchmark": "transport", "sizes": {}}
    for name, size in SIZES.items():
        nbytes = size["width"] * size["height"] * size["channels"] * np.dtype(size["dtype"]).itemsize
        count = args.frames or max(20, int(1.5e9 / nbytes))
        rt, raw = [], []
        drops = 0
        for i in range(args.repeats):
            r = run_runtime(size, count)
            drops += r["drops"] + (count - r["count"])
            rt.append(r["bytes"] / r["elapsed_s"])
            w = run_raw(size, count)
            raw.append(w["bytes"] / w["elapsed_s"])
            print(f"{name:12s} repeat {i + 1}: runtime {rt[-1] / 1e6:8.1f} MB/s  raw {raw[-1] / 1e6:8.1f} MB/s  "
                  f"ratio {rt[-1] / raw[-1]:.3f}", file=sys.stderr)
        ratios = [a / b for a, b in zip(rt, raw)]
        median_rt, median_raw = statistics.median(rt), statistics.median(raw)
        entry = {"frame_bytes": nbytes, "frames_per_run": count, "repeats": args.repeats,
                 "runtime_MBps": round(median_rt / 1e6, 1), "raw_MBps": round(median_raw / 1e6, 1),
                 "ratio": round(median_rt / median_raw, 3),  # of the medians: runtime_MBps / raw_MBps
                 "ratios": [round(r, 3) for r in ratios], "drops": drops, "target_ratio": TARGET}
        entry["meets_target"] = entry["ratio"] >= TARGET and drops == 0
        result["sizes"][name] = entry
        print(f"{name:12s} median: runtime {entry['runtime_MBps']:8.1f} MB/s  raw {entry['raw_MBps']:8.1f} MB/s  "
              f"ratio of medians {entry['ratio']:.3f} (per repeat {entry['ratios']})  drops {drops}",
              file=sys.stderr)
    result["meets_target"] = all(e["meets_target"] for e in result["sizes"].values())
    if args.curve:
        result["curve"] = curve_cost(args.repeats, args.frames)
    print(json.dumps(result))


def curve_cost(repeats: int, frames: int) -> dict:
    """What ZeroMQ CURVE (encryption + authentication) costs on 24 MB frames against plain tcp: raw pyzmq
    PUSH/PULL over loopback tcp, alternating, ratio of the medians; and the graph's own tcp transport (CURVE on
    every socket) against the raw CURVE pair, in the same run."""
    import socket
    size = SIZES["12mp_mono16"]
    nbytes = size["width"] * size["height"] * size["channels"] * np.dtype(size["dtype"]).itemsize
    count = frames or max(10, int(0.6e9 / nbytes))
    plain, curve, graph = [], [], []
    drops = 0
    for i in range(repeats):
        for label, keys, out in (("plain", None, plain), ("curve", zmq.curve_keypair(), curve)):
            with socket.socket() as s:
                s.bind(("127.0.0.1", 0))
                port = s.getsockname()[1]
            w = run_raw(size, count, endpoint=f"tcp://127.0.0.1:{port}", curve=keys)
            out.append(w["bytes"] / w["elapsed_s"])
        r = run_runtime(size, count, transport="tcp")
        drops += r["drops"] + (count - r["count"])
        graph.append(r["bytes"] / r["elapsed_s"])
        print(f"curve        repeat {i + 1}: plain tcp {plain[-1] / 1e6:8.1f} MB/s  CURVE {curve[-1] / 1e6:8.1f} MB/s"
              f"  ratio {curve[-1] / plain[-1]:.3f}  graph on tcp (CURVE) {graph[-1] / 1e6:8.1f} MB/s",
              file=sys.stderr)
    entry = {"frame_bytes": nbytes, "frames_per_run": count, "repeats": repeats,
             "plain_tcp_MBps": round(statistics.median(plain) / 1e6, 1),
             "curve_MBps": round(statistics.median(curve) / 1e6, 1),
             "ratio": round(statistics.median(curve) / statistics.median(plain), 3),
             "ratios": [round(c / p, 3) for c, p in zip(curve, plain)],
             "graph_tcp_MBps": round(statistics.median(graph) / 1e6, 1),
             "graph_vs_raw_curve": round(statistics.median(graph) / statistics.median(curve), 3), "graph_drops": drops}
    print(f"curve        median: plain tcp {entry['plain_tcp_MBps']:8.1f} MB/s  CURVE {entry['curve_MBps']:8.1f} MB/s  "
          f"ratio of medians {entry['ratio']:.3f}; graph on tcp {entry['graph_tcp_MBps']:8.1f} MB/s, "
          f"{entry['graph_vs_raw_curve']:.3f} of raw CURVE, drops {drops}", file=sys.stderr)
    return entry


if __name__ == "__main__":
    main()
