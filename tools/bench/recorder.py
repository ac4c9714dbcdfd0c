"""Recorder benchmark: recording 4 MP mono16 frames through the graph against a raw write.

    python -m tools.bench.recorder [--frames N] [--repeats R] [--settings default,buffered,lz4-frames,zstd-frames]

Per setting -- ``default`` (the recorder's defaults: O_DIRECT, frames written
as they came, small messages in lz4 chunks), ``buffered`` (``io: buffered``,
through the page cache), ``lz4-frames`` and ``zstd-frames`` (frames
compressed too, ``compress_large: true``) -- in the same run and alternating
with the raw writes:

* ``recorder``: a launched graph ``synthetic_source -> recorder`` (reliable),
  frames of a noisy shaded disc (they compress like real photographs),
  timed from the first frame published to the last one written and flushed
  (the recorder's Stats report both);
* ``raw``: the same bytes written sequentially to a file on the same disk,
  one ``write`` per frame, both ways a program can: through the page cache
  (``raw buffered``) and with ``O_DIRECT`` from a page-aligned copy of the
  frame made before the clock starts (``raw direct``). The ratio is taken
  against the faster of the two in each repeat: the best this disk did.

Both are timed until the data is on the disk: ``os.fsync`` of the file is
part of both times (without it the comparison is of memory copies into the
page cache, not of writing to a disk), and both start from a settled disk
(``os.sync()`` first), so that one run's write-back does not slow the next.

Prints a table, then one JSON line: throughput of both, their ratio (median
over repeats), the drop count (publisher seq vs file), and the file's
overhead and compression ratio. Target: ratio >= 0.7 for the default
setting, zero drops.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

W, H = 2048, 2048


def settle() -> None:
    """Let the previous run's dirty pages reach the disk before timing the next one."""
    os.sync()
    time.sleep(1.0)


def raw_write(folder: Path, image: bytes, count: int, direct: bool) -> float:
    """Bytes per second writing ``image`` ``count`` times and fsync'ing (``direct``: with O_DIRECT)."""
    import mmap
    path = folder / "raw.bin"
    buf = mmap.mmap(-1, len(image))  # page-aligned, as O_DIRECT needs
    buf[:] = image
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | (os.O_DIRECT if direct else 0)
    settle()
    t0 = time.perf_counter()
    fd = os.open(path, flags, 0o644)
    try:
        for _ in range(count):
            os.write(fd, buf)
        os.fsync(fd)
    finally:
        os.close(fd)
    dt = time.perf_counter() - t0
    path.unlink()
    buf.close()
    return count * len(image) / dt


SETTINGS = {"default": {}, "buffered": {"io": "buffered"},
            "lz4-frames": {"compression": "lz4", "compress_large": True},
            "zstd-frames": {"compression": "zstd", "compress_large": True}}


def recorder_run(folder: Path, count: int, setting: str) -> dict:
    import secrets
    import signal
    from lightstage.messages.recording import open_recording
    from lightstage.tools.client import GraphClient, GraphError
    out = folder / f"rec-{setting}"
    launch = folder / "bench.yaml"
    launch.write_text(json.dumps({"nodes": [
        {"name": "src", "type": "synthetic_source",
         "params": {"width": W, "height": H, "dtype": "u2", "count": count, "content": "noise",
                    "start_delay_s": 0.2}},
        {"name": "recorder", "type": "recorder",
         "params": {"topics": ["frames"], "output_dir": str(out), "name": "bench", "stats_period_s": 0.2,
                    **SETTINGS[setting]}}]}))
    gid = "bench-" + secrets.token_hex(3)
    settle()
    proc = subprocess.Popen([sys.executable, "-m", "lightstage.tools.cli", "launch", "--id", gid, str(launch)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 600
        client = None
        while time.monotonic() < deadline:
            try:
                client = client or GraphClient(gid)
                rec_node = next(n for n in client.request("nodes") if n["name"] == "recorder")
                extra = (rec_node.get("stats") or {}).get("extra", {})
                if extra.get("written", 0) >= count:
                    break
            except (GraphError, StopIteration):
                if proc.poll() is not None:
                    raise RuntimeError(proc.stderr.read()[-3000:])
            time.sleep(0.1)
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(30)
    with open(out / "bench.mcap", "rb+") as fh:  # what the recorder left in the page cache, to the disk
        t0 = time.perf_counter()
        os.fsync(fh.fileno())
        fsync_s = time.perf_counter() - t0
    rec = open_recording(out / "bench.mcap")
    msgs = list(rec.messages(["frames"]))
    seqs = sorted(m.sequence for m in msgs)
    drops = count - len(msgs) + sum(b - a - 1 for a, b in zip(seqs, seqs[1:]))
    stats = rec.metadata.get("recorder_stats", {})
    t = json.loads(stats.get("timing", "{}"))
    size = (out / "bench.mcap").stat().st_size
    payload = sum(len(m.data) for m in msgs)
    (out / "bench.mcap").unlink()
    return {"bytes": count * W * H * 2,
            "elapsed_s": t.get("last_write_s", 0) - t.get("first_receive_s", 0) + fsync_s,
            "drops": drops, "file_bytes": size, "payload_bytes": payload}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--settings", default=",".join(SETTINGS))
    args = ap.parse_args(argv)
    from lightstage.nodes.synthetic_source.__main__ import synthetic_image
    image = synthetic_image(W, H, 1, "u2", "noise").tobytes()
    result = {"benchmark": "recorder", "frame": "2048x2048 mono16 (8 MiB)", "frames": args.frames,
              "settings": {}}
    with tempfile.TemporaryDirectory(dir=".") as d:
        folder = Path(d)
        for comp in args.settings.split(","):
            rec_tp, raw_buf, raw_dir, drops, runs = [], [], [], 0, []
            for _ in range(args.repeats):
                raw_buf.append(raw_write(folder, image, args.frames, direct=False))
                raw_dir.append(raw_write(folder, image, args.frames, direct=True))
                r = recorder_run(folder, args.frames, comp)
                rec_tp.append(r["bytes"] / max(r["elapsed_s"], 1e-9))
                drops += r["drops"]
                runs.append(r)
            raw_tp = [max(a, b) for a, b in zip(raw_buf, raw_dir)]
            ratios = [a / b for a, b in zip(rec_tp, raw_tp)]
            entry = {"recorder_MBps": round(statistics.median(rec_tp) / 1e6, 1),
                     "raw_MBps": round(statistics.median(raw_tp) / 1e6, 1),
                     "raw_buffered_MBps": round(statistics.median(raw_buf) / 1e6, 1),
                     "raw_direct_MBps": round(statistics.median(raw_dir) / 1e6, 1),
                     "ratio": round(statistics.median(ratios), 3), "ratios": [round(x, 3) for x in ratios],
                     "drops": drops,
                     "file_over_payload": round(runs[-1]["file_bytes"] / runs[-1]["payload_bytes"], 4),
                     "file_over_raw_frames": round(runs[-1]["file_bytes"] / runs[-1]["bytes"], 4)}
            result["settings"][comp] = entry
            print(f"{comp:11s} recorder {entry['recorder_MBps']:8.1f} MB/s  raw {entry['raw_MBps']:8.1f} MB/s "
                  f"(buffered {entry['raw_buffered_MBps']:.0f}, direct {entry['raw_direct_MBps']:.0f})  "
                  f"ratio {entry['ratio']:.3f} {entry['ratios']}  drops {drops}  file/frames "
                  f"{entry['file_over_raw_frames']:.3f}", file=sys.stderr)
    d = result["settings"].get("default")
    result["meets_target"] = bool(d and d["ratio"] >= 0.7 and d["drops"] == 0)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
