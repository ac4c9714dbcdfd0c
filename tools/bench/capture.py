"""Capture throughput through the live graph: patterns per second, the software's time per step, maps latency.

    python -m lightstage.tools.bench.capture [--cameras 1,3,8] [--resolution 2048] [--exposure-s 0.1]
        [--settle-s 0.01] [--readout-s 0.005] [--sessions 1] [--no-maps] [--exr-compression zip]

For each number of cameras it launches a real graph (separate processes, ZeroMQ): simulated lights with
``settle_s``, that many simulated cameras at ``resolution``^2 in ``realtime`` mode (a photograph is delivered
when a triggered sensor would deliver it: the latch, then the exposure, then the readout; their gain set so
the photographs hold what the camera's default exposure gives, not saturated ones), one separator,
one roughness node writing maps. It runs a warm-up session (the cameras render the scene once; the lookup
table is built), then measures ``--sessions`` sessions from the outside, through the graph's own lossy topics:
``lights/state`` (when each pattern latched), every camera's ``notices`` (when its photograph was taken
and when the frame was out) and ``roughness/log`` (when each camera's maps were on disk).

Per step, the hardware's own time is ``settle_s + exposure_s + readout_s``; the step period is the time
between two latches; what the software adds is the difference, split into the first camera's start
(how long after the lights settled, latch + settle_s, its exposure began: the lights announce the state as
they latch, so its way to the cameras overlaps the settle time and counts only where it is longer, plus the
camera's wake-up), the spread between the cameras' photographs, the camera side (last photograph taken ->
its frame published) and the light side (frame out -> next pattern latched: the notice, the
sequencer, the LED command); each session's slowest step is split the same way (``slowest_step``). Beside them, not part of the sum: the state's way out (latch -> announced). Also: drops on every subscription (reliable and latest), frames the
simulator computed later than its sensor would have delivered them (``late_frames``: then the numbers
include simulation time, and say so), and the time from the last photograph to the last camera's maps on
disk with the lowest valid fraction among the cameras' maps (``--no-maps``: no roughness node), and the
garbage collections Python started by itself in each node during the measured sessions (``gc``: from each
node's Stats; a full one can stall a step). Beside them, in the same run, the machine's floor: a small message
to an idle process and back over raw pyzmq (:func:`wake_floor_ms`), the two hops every step needs. Prints a line per run, then one JSON line. Target: < 2 ms added per
step, no drops.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from lightstage.nodes.camera.spec import SPEC as CAMERA_SPEC
from lightstage.nodes.roughness.mapfiles import EXR_COMPRESSIONS

TARGET_MS = 2.0


def launch_text(cameras: int, resolution: int, *, exposure_s: float, settle_s: float, readout_s: float,
                out: Path, maps: bool = True, exr_compression: str = "zip") -> str:
    """A capture graph with ``cameras`` simulated cameras on an arc in front of the subject."""
    names = [f"cam{i}" for i in range(cameras)]
    lines = ["nodes:", "  - name: lights", "    type: light_controller", "    required: true", "    params:",
             "      backend: sim", f"      cameras: [{', '.join(names)}]", f"      settle_s: {settle_s}",
             "      ready_timeout_s: 600.0", "      frame_timeout_s: 300.0", "      scene: {name: orange}"]
    for i, name in enumerate(names):
        a = 0.0 if cameras == 1 else math.radians(-60 + 120 * i / (cameras - 1))
        eye = [round(4 * math.sin(a), 4), round(0.4 * math.sin(3 * a), 4), round(4 * math.cos(a), 4)]
        lines += [f"  - name: {name}", "    type: camera", "    params:",
                  f"      width: {resolution}", f"      height: {resolution}", f"      eye: {eye}",
                  f"      exposure_s: {exposure_s}", f"      readout_s: {readout_s}", "      realtime: true",
                  # the photographs exposed as at the camera's default exposure (longer ones would saturate)
                  f"      gain: {round(CAMERA_SPEC.params['exposure_s'].default / exposure_s, 6)}", "      noise: false"]
    lines += ["  - name: separator", "    type: separator"]
    if maps:
        lines += ["  - name: roughness", "    type: roughness", "    params:", f"      output_dir: {out}",
                  f"      exr_compression: {exr_compression}"]
    return "\n".join(lines) + "\n"


class Watch:
    """Reads a few small topics of the graph on threads; keeps (message, meta) in arrival order."""

    def __init__(self, client, topics):
        self.readers = [client.subscribe(t, hwm=10_000) for t in topics]
        self.items: list = []
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.threads = [threading.Thread(target=self._run, args=(r,), daemon=True) for r in self.readers]
        for t in self.threads:
            t.start()

    def _run(self, reader):
        while not self.stop.is_set():
            item = reader.read(0.2)
            if item is not None:
                with self.lock:
                    self.items.append(item)

    def take(self) -> list:
        with self.lock:
            out, self.items = self.items, []
        return out

    def close(self):
        self.stop.set()
        for t in self.threads:
            t.join(2)
        for r in self.readers:
            r.close()


def _wait_done(client, watch: Watch, session: str, cameras: int, timeout_s: float, seen: list, maps: bool) -> None:
    """Until every camera's maps are on disk (``maps``) or the session has ended."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        seen += watch.take()
        if not maps:
            if client.command("lights", "result", {"session": session})["status"] != "running":
                time.sleep(0.5)  # the watch's last notices
                seen += watch.take()
                return
            time.sleep(0.2)
            continue
        done = {m.fields.get("camera") for m, _ in seen if getattr(m, "event", "") == "roughness.maps_written"
                and m.fields.get("session") == session}
        if len(done) >= cameras:
            return
        time.sleep(0.1)
    raise TimeoutError(f"session {session}: not done within {timeout_s:.0f} s")


def measure_session(items: list, session: str, cameras: int, settle_s: float, sensor_s: float) -> dict:
    """The numbers of one session from what the watch saw (see the module docstring)."""
    from lightstage.messages.types import FrameNotice, LightState, Log

    latch = {m.step: m.capture_ns for m, _ in items if isinstance(m, LightState) and m.session == session}
    announced = {m.step: meta.publish_ns for m, meta in items if isinstance(m, LightState) and m.session == session}
    shot: dict[int, list] = {}
    out: dict[int, list] = {}
    for m, meta in items:
        if isinstance(m, FrameNotice) and m.session == session and m.step >= 0 and m.status == "ok":
            shot.setdefault(m.step, []).append(m.capture_ns)
            out.setdefault(m.step, []).append(meta.publish_ns)
    written = [m for m, _ in items if isinstance(m, Log) and m.event == "roughness.maps_written"
               and m.fields.get("session") == session]
    maps = [m.capture_ns for m in written]
    steps = sorted(latch)
    complete = [k for k in steps if len(shot.get(k, [])) == cameras]
    if len(steps) < 2 or len(complete) != len(steps):
        raise RuntimeError(f"session {session}: saw {len(steps)} latches and {len(complete)} complete steps "
                           "(the watch's lossy subscriptions missed some: rerun)")
    hardware_s = settle_s + sensor_s
    period = np.diff([latch[k] for k in steps]) / 1e9
    # a camera's exposure starts when the lights have settled (or the state reached it, if later): its
    # photograph is taken sensor_s after that
    state_out = np.array([announced[k] - latch[k] for k in steps[:-1]]) / 1e9
    first_late = np.array([min(shot[k]) - latch[k] for k in steps[:-1]]) / 1e9 - settle_s - sensor_s
    spread = np.array([max(shot[k]) - min(shot[k]) for k in steps[:-1]]) / 1e9
    camera_side = np.array([max(out[k]) - max(shot[k]) for k in steps[:-1]]) / 1e9
    light_side = np.array([latch[k1] - max(out[k]) for k, k1 in zip(steps[:-1], steps[1:])]) / 1e9
    added = period - hardware_s
    worst = int(np.argmax(added))
    last_photo = max(max(shot[k]) for k in steps)
    return {"steps": len(steps), "patterns_per_s": round(1.0 / float(np.mean(period)), 3),
            "step_period_ms": round(1e3 * float(np.mean(period)), 2),
            "hardware_ms": round(1e3 * hardware_s, 2),
            "added_ms_mean": round(1e3 * float(np.mean(added)), 2),
            "added_ms_p95": round(1e3 * float(np.percentile(added, 95)), 2),
            "added_ms_max": round(1e3 * float(np.max(added)), 2),
            "camera_side_ms": round(1e3 * float(np.mean(camera_side)), 2),
            "light_side_ms": round(1e3 * float(np.mean(light_side)), 2),
            "first_exposure_late_ms": round(1e3 * float(np.mean(first_late)), 2),
            "latch_to_state_ms": round(1e3 * float(np.mean(state_out)), 2),
            "camera_spread_ms": round(1e3 * float(np.mean(spread)), 2),
            # the slowest step, split the same way: where an outlier's time went
            "slowest_step": {"step": int(steps[worst]), "added_ms": round(1e3 * float(added[worst]), 2),
                             **{k: round(1e3 * float(v[worst]), 2) for k, v in
                                (("first_exposure_late_ms", first_late), ("camera_spread_ms", spread),
                                 ("camera_side_ms", camera_side), ("light_side_ms", light_side))}},
            # what the maps are worth: a bench of saturated photographs would time maps nobody can use
            "maps_valid_fraction": min((float(m.fields.get("valid_fraction", -1.0)) for m in written), default=None),
            "last_photo_to_maps_s": round((max(maps) - last_photo) / 1e9, 3) if maps and len(maps) >= cameras
            else None}


def _echo(inbound: str, outbound: str) -> None:
    import zmq
    ctx = zmq.Context()
    sub, pub = ctx.socket(zmq.SUB), ctx.socket(zmq.PUB)
    sub.connect(inbound)
    sub.subscribe(b"")
    pub.bind(outbound)
    while True:
        frames = sub.recv_multipart()
        if frames[0] == b"quit":
            break
        pub.send_multipart(frames)


def wake_floor_ms(rounds: int = 40, idle_s: float = 0.1) -> float:
    """Median round trip of a small message between two idle processes over raw pyzmq PUB/SUB (ipc): the
    two hops a step needs at least (the state to a camera, its notice back), each waking a process that
    slept through an exposure. What this machine's scheduler costs before any of the graph's code runs."""
    import multiprocessing
    import zmq

    with tempfile.TemporaryDirectory(prefix="lsfloor-") as d:
        a, b = f"ipc://{d}/a", f"ipc://{d}/b"
        ctx = zmq.Context()
        pub, sub = ctx.socket(zmq.PUB), ctx.socket(zmq.SUB)
        pub.bind(a)
        sub.connect(b)
        sub.subscribe(b"")
        echo = multiprocessing.get_context("spawn").Process(target=_echo, args=(a, b), daemon=True)
        echo.start()
        try:
            times = []
            deadline = time.monotonic() + 30
            while len(times) < rounds and time.monotonic() < deadline:
                time.sleep(idle_s)
                t0 = time.perf_counter()
                pub.send_multipart([b"step", b"x" * 200])
                if sub.poll(1000):
                    sub.recv_multipart()
                    times.append(time.perf_counter() - t0)
            pub.send_multipart([b"quit"])
            echo.join(5)
        finally:
            if echo.is_alive():
                echo.kill()
            pub.close(0)
            sub.close(0)
            ctx.term()
    if len(times) < rounds // 2:
        raise RuntimeError("the echo process did not answer")
    return round(1e3 * float(np.median(times)), 3)


def _late_frames(client) -> int:
    return sum(((n.get("stats") or {}).get("extra") or {}).get("late_frames", 0)
               for n in client.request("nodes") if n["type"] == "camera")


def _gc_pauses(client) -> dict:
    """Each node's garbage collections as its latest Stats count them (the runtime's ``extra.gc``)."""
    return {n["name"]: ((n.get("stats") or {}).get("extra") or {}).get("gc") or {} for n in client.request("nodes")}


def gc_during(before: dict, after: dict) -> dict:
    """The collections Python started by itself in each node between two :func:`_gc_pauses` (full ones walk
    what a process holds; see nodes/runtime/node.py): per node, collections per generation and pauses over
    5 ms; and the longest pause of any node since it started (a maximum cannot be taken between two times)."""
    per_node = {}
    for name, a in after.items():
        b = before.get(name) or {}
        if "collections" not in a:
            continue
        per_node[name] = {"collections": [x - y for x, y in zip(a["collections"], b.get("collections", [0, 0, 0]))],
                          "pauses_over_5_ms": a["pauses_over_5_ms"] - b.get("pauses_over_5_ms", 0)}
    return {"per_node": per_node, "pauses_over_5_ms": sum(v["pauses_over_5_ms"] for v in per_node.values()),
            "full_collections": sum(v["collections"][2] for v in per_node.values()),
            "longest_pause_ms_since_start": max((a.get("longest_pause_ms", 0.0) for a in after.values()), default=0.0)}


def run(cameras: int, resolution: int, *, exposure_s: float, settle_s: float, readout_s: float,
        sessions: int = 1, maps: bool = True, exr_compression: str = "zip", timeout_s: float = 1800.0) -> dict:
    from lightstage.tools.client import GraphClient, GraphError

    with tempfile.TemporaryDirectory(prefix="lsbench-") as tmp:
        tmp = Path(tmp)
        graph = tmp / "graph.yaml"
        graph.write_text(launch_text(cameras, resolution, exposure_s=exposure_s, settle_s=settle_s,
                                     readout_s=readout_s, out=tmp / "maps", maps=maps,
                                     exr_compression=exr_compression))
        (tmp / "run").mkdir()
        env = dict(os.environ, LIGHTSTAGE_RUN_DIR=str(tmp / "run"))
        previous_run_dir = os.environ.get("LIGHTSTAGE_RUN_DIR")
        os.environ["LIGHTSTAGE_RUN_DIR"] = env["LIGHTSTAGE_RUN_DIR"]  # this process's client finds that graph
        log = open(tmp / "launch.log", "w")
        proc = subprocess.Popen([sys.executable, "-m", "lightstage.tools.cli", "launch", str(graph)], env=env,
                                stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        watch = None
        try:
            deadline = time.monotonic() + 120
            while True:
                try:
                    client = GraphClient()
                    break
                except GraphError:
                    if proc.poll() is not None or time.monotonic() > deadline:
                        raise RuntimeError(f"the graph did not start:\n{(tmp / 'launch.log').read_text()[-3000:]}")
                    time.sleep(0.1)
            client.wait_ready(120)
            names = [f"cam{i}" for i in range(cameras)]
            watch = Watch(client, ["lights/state", *(["roughness/log"] if maps else []),
                                   *[f"{c}/notices" for c in names]])
            time.sleep(1.0)  # the watch's subscriptions join before the first session
            seen: list = []
            t0 = time.monotonic()
            warm = client.command("lights", "capture", {})["session"]
            _wait_done(client, watch, warm, cameras, timeout_s, seen, maps)
            warm_s = time.monotonic() - t0
            time.sleep(2.5)  # the cameras' next Stats count the warm-up's late frames
            late_before = _late_frames(client)
            gc_before = _gc_pauses(client)
            results = []
            for _ in range(sessions):
                seen = []
                sid = client.command("lights", "capture", {})["session"]
                _wait_done(client, watch, sid, cameras, timeout_s, seen, maps)
                results.append(measure_session(seen, sid, cameras, settle_s, exposure_s + readout_s))
            time.sleep(2.5)  # every node's next Stats carries the session's counters
            drops = {"reliable": 0, "latest": 0}
            for topic in client.request("topics"):
                for sub in topic["subscribers"]:
                    drops["reliable" if sub["mode"] == "reliable" else "latest"] += sub["drops"]
            late = _late_frames(client) - late_before
            gc_pauses = gc_during(gc_before, _gc_pauses(client))
        finally:
            if watch is not None:
                watch.close()
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(60)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
            log.close()
            if previous_run_dir is None:
                os.environ.pop("LIGHTSTAGE_RUN_DIR", None)
            else:
                os.environ["LIGHTSTAGE_RUN_DIR"] = previous_run_dir
    typical = sorted(results, key=lambda r: r["added_ms_mean"])[len(results) // 2]  # the median session
    return {"cameras": cameras, "resolution": resolution, "maps": maps,
            "exr_compression": exr_compression if maps else None, "exposure_s": exposure_s, "settle_s": settle_s,
            "readout_s": readout_s, "warm_up_s": round(warm_s, 1), "sessions": results, **typical, "drops": drops,
            "late_frames": late, "simulation_included": late > 0, "gc": gc_pauses,
            "meets_target": typical["added_ms_mean"] < TARGET_MS and drops["reliable"] == 0 and drops["latest"] == 0
            and late == 0}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cameras", default="1,3,8", help="numbers of cameras, comma-separated")
    ap.add_argument("--resolution", type=int, default=2048, help="image width and height (2048: 4 MP)")
    ap.add_argument("--exposure-s", type=float, default=0.1)
    ap.add_argument("--settle-s", type=float, default=0.01)
    ap.add_argument("--readout-s", type=float, default=0.005)
    ap.add_argument("--sessions", type=int, default=1, help="measured sessions per run, after a warm-up one (the median one leads the JSON)")
    ap.add_argument("--no-maps", action="store_true", help="no roughness node: lights, cameras and separator only "
                    "(8 simulated 4 MP cameras with the maps take ~21 GB)")
    ap.add_argument("--exr-compression", default="zip", choices=tuple(EXR_COMPRESSIONS),
                    help="the roughness node's (roughness.exr_compression): how long the maps take to reach the disk")
    args = ap.parse_args(argv)
    floor = wake_floor_ms()
    print(f"floor: a small message there and back between two idle processes (raw pyzmq): {floor} ms",
          file=sys.stderr)
    runs = []
    for n in (int(x) for x in args.cameras.split(",")):
        r = run(n, args.resolution, exposure_s=args.exposure_s, settle_s=args.settle_s, readout_s=args.readout_s,
                sessions=args.sessions, maps=not args.no_maps, exr_compression=args.exr_compression)
        r["added_over_floor"] = round(r["added_ms_mean"] / floor, 2)
        runs.append(r)
        print(f"{n} camera(s) at {args.resolution}^2{'' if r['maps'] else ' (no maps)'}: {r['patterns_per_s']} patterns/s, step {r['step_period_ms']} ms "
              f"for {r['hardware_ms']} ms of hardware: +{r['added_ms_mean']} ms (p95 {r['added_ms_p95']}; first "
              f"exposure late {r['first_exposure_late_ms']}, spread {r['camera_spread_ms']}, camera side "
              f"{r['camera_side_ms']}, light side {r['light_side_ms']}); last photograph -> maps {r['last_photo_to_maps_s']} s (valid "
              f"{r['maps_valid_fraction']}); drops "
              f"{r['drops']}; late simulated frames {r['late_frames']}; garbage collections over 5 ms in the measured "
              f"sessions {r['gc']['pauses_over_5_ms']} (full ones {r['gc']['full_collections']})", file=sys.stderr)
    print(json.dumps({"benchmark": "capture", "runs": runs, "floor_ms": floor, "target_added_ms_per_step": TARGET_MS,
                      "meets_target": all(r["meets_target"] for r in runs)}))


if __name__ == "__main__":
    main()
