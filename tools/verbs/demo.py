"""`lightstage demo`: the main job, end to end, on embedded defaults.

Launches ``launch/sim_capture.yaml`` (simulated lights and camera, the
``orange`` scene), captures one session, lets the graph write the maps,
stops the graph, then lays out a summary figure like the seed's Figure 1:
specular albedo, specular normal, roughness, a Torrance-Sparrow rendering of
the estimated maps under one LED, and the simulator's photograph under that
LED. Prints where everything is and, last, one JSON line with the accuracy
against the simulator's ground truth over valid pixels.
"""

from __future__ import annotations

import json
import os
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from .common import fail, resolve_launch_file


def register(sub) -> None:
    p = sub.add_parser("demo", help="simulated capture end to end: maps, figure, accuracy (what `make demo` runs)")
    p.add_argument("what", nargs="?", default="capture", choices=["capture", "calibration"],
                   help="capture (default): one session, maps, figure; calibration: calibrate a simulated "
                        "perturbed rig end to end (tools/verbs/demo_calibration.py)")
    p.add_argument("--out", default=None, help="output folder (default: ./captures, ./calibration-demo)")
    p.add_argument("--scene", default="orange", help="simulator scene (orange, chart, sphere, ...)")
    p.add_argument("--pattern-set", default="isotropic", choices=["isotropic", "anisotropic"])
    p.add_argument("--resolution", type=int, default=512, help="simulated camera width and height")
    p.add_argument("--timeout", type=float, default=600.0)
    c = p.add_argument_group("calibration")
    c.add_argument("--views", type=int, default=13, help="ChArUco board views (the origin, then as many facing each camera)")
    c.add_argument("--width", type=int, default=640)
    c.add_argument("--height", type=int, default=480)
    c.add_argument("--supersample", type=int, default=3, help="simulator rays per pixel along each axis")
    c.add_argument("--seed", type=int, default=5, help="which perturbed rig")
    p.set_defaults(func=run)


def say(text: str) -> None:
    print(f"[demo] {text}", file=sys.stderr, flush=True)


def _load_kernel() -> None:
    """The estimator's compiled kernel, before the graph needs it: an installation that never compiled it (a
    wheel from pip; ``make install`` does it) compiles it now, once, and says so rather than wait silently. The
    separator's too (~2 s), rather than in the node while the first frames come."""
    import threading

    from lightstage.nodes.roughness import fused
    from lightstage.nodes.separator import fused as separator_fused

    notice = threading.Timer(2.0, say, ["compiling the estimator's kernel (the first run of this installation "
                                        "does, once: ~25 s; numba caches it)"])
    notice.start()
    try:
        fused.load()
        separator_fused.load()
    finally:
        notice.cancel()


def run(args) -> int:
    from lightstage.tools.client import GraphError
    from lightstage.tools.progress import StageBars
    from .capture import capture

    if args.what == "calibration":
        from . import demo_calibration
        args.out = args.out or "calibration-demo"
        return demo_calibration.run(args)
    t_start = time.monotonic()
    out = Path(args.out or "captures").resolve()
    out.mkdir(parents=True, exist_ok=True)
    graph_id = f"demo-{secrets.token_hex(3)}"
    launch_file = resolve_launch_file("sim_capture")
    cmd = [sys.executable, "-m", "lightstage.tools.cli", "launch", "--id", graph_id, str(launch_file), f"output_dir:={out}", f"scene:={args.scene}", f"pattern_set:={args.pattern_set}",
           f"resolution:={args.resolution}"]
    _load_kernel()
    log_path = out / "demo-graph.log"
    say(f"launching {launch_file.name} (log: {log_path})")
    with open(log_path, "w") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            client = _wait_for_graph(graph_id, proc, timeout_s=60.0)
            client.wait_ready(60.0)
            t_ready = time.monotonic()
            say("graph ready; capturing one session")
            with StageBars("demo") as bars:
                result = capture(client, maps=True, timeout_s=args.timeout, progress=bars)
            t_captured = time.monotonic()
        except GraphError as exc:
            _stop(proc)
            return fail(f"demo failed: {exc}\n{_tail(log_path)}")
        finally:
            if proc.poll() is None:
                _stop(proc)
    if result.get("status") != "complete" or "cam0" not in result.get("maps", {}):
        return fail(f"session did not complete: {json.dumps(result)}\n{_tail(log_path)}")
    folder = Path(result["maps"]["cam0"]["folder"])
    say(f"session {result['session']}: {result['frames_received']} frames, maps in {folder}")
    report = summarise(folder, args, result)
    report["timing_s"] = {"launch_to_ready": round(t_ready - t_start, 2), "capture_and_maps": round(
        t_captured - t_ready, 2), "total": round(time.monotonic() - t_start, 2)}
    (folder / "demo.json").write_text(json.dumps(report, indent=1))
    say(f"figure: {folder / 'summary.png'}")
    say(f"maps:   {folder} (EXR + PNG previews + maps.json)")
    say(f"report: {folder / 'demo.json'}")
    print(json.dumps(report))
    return 0 if report["accuracy"]["valid_pixels"] > 0 else 1


def _wait_for_graph(graph_id: str, proc, timeout_s: float):
    from lightstage.tools.client import GraphClient, GraphError

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return GraphClient(graph_id)
        except GraphError:
            if proc.poll() is not None:
                raise GraphError(f"the launcher exited with code {proc.returncode}") from None
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


def _stop(proc) -> None:
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(5)


def _tail(path: Path, n: int = 30) -> str:
    try:
        return "\n".join(path.read_text().splitlines()[-n:])
    except OSError:
        return ""


def summarise(folder: Path, args, result: dict) -> dict:
    """Accuracy against the simulator's ground truth, validation rendering, the summary figure."""
    from lightstage.messages.layouts import Layout
    from lightstage.nodes.camera.sim.scenes import SimCamera, make_scene
    from lightstage.nodes.roughness.mapfiles import read_maps
    from lightstage.tools.rendering import compare, nearest_led, olat_emission, render_scene, scene_from_maps

    maps, sidecar = read_maps(folder)
    K = np.asarray(sidecar["intrinsics"]).reshape(3, 3)
    pose = np.asarray(sidecar["pose"]).reshape(4, 4)
    scene_desc = dict(sidecar.get("scene") or {"name": args.scene})
    cam = SimCamera(args.resolution, args.resolution)
    if not np.allclose(cam.K, K) or not np.allclose(cam.pose, pose):
        raise RuntimeError("the capture's camera is not the demo's default camera")
    truth = make_scene(scene_desc.pop("name"), cam, **scene_desc)
    layout = Layout.from_dict(sidecar["layout"])
    valid = maps["valid"].astype(bool) & truth.mask
    n = maps["specular_normal"][valid].astype(np.float64)
    gt = truth.normal[valid]
    nerr = np.degrees(np.arctan2(np.linalg.norm(np.cross(n, gt), axis=-1), np.sum(n * gt, -1)))
    mrel = np.abs(maps["beckmann_m"][valid] / truth.m1[valid] - 1)
    arel = np.abs(maps["specular_albedo_coeff"][valid] / truth.specular_albedo[valid] - 1)
    # Validation: one LED up and to the left of the camera, as in the seed's Figure 1 (d)/(e).
    led = nearest_led(layout, [-0.45, 0.5, 0.75])
    emission = olat_emission(layout, led)
    photo = render_scene(truth, layout, emission)
    rendering = render_scene(scene_from_maps(maps, K, pose, mask=valid), layout, emission)
    metrics = compare(rendering, photo, valid)
    from lightstage.nodes.roughness.estimate import FLAGS
    signal = (maps["flags"] & (FLAGS["no_signal"] | FLAGS["low_signal"] | FLAGS["saturated"])) == 0
    _figure(folder / "summary.png", maps, render_scene(scene_from_maps(maps, K, pose, mask=signal), layout, emission),
            photo, signal, truth.mask)
    return {"demo": "sim_capture", "session": result["session"], "scene": args.scene, "folder": str(folder),
            "accuracy": {"valid_pixels": int(valid.sum()), "object_pixels": int(truth.mask.sum()),
                         "valid_fraction_of_object": round(float(valid.sum() / max(truth.mask.sum(), 1)), 4),
                         "median_normal_error_deg": round(float(np.median(nerr)), 4) if nerr.size else None,
                         "median_relative_m_error": round(float(np.nanmedian(mrel)), 4) if mrel.size else None,
                         "median_relative_albedo_error": round(float(np.nanmedian(arel)), 4) if arel.size else None},
            "validation": {"led": led, "led_direction": [round(x, 4) for x in layout.directions[led].tolist()],
                           **metrics},
            "frames": result["frames_received"], "retries": result["retries"]}


def _figure(path: Path, maps: dict, rendering, photo, valid, object_mask) -> None:
    """The five panels; ``valid`` here is where the maps have signal (confidence aside)."""
    import cv2
    from lightstage.nodes.roughness.mapfiles import preview, write_png

    def tone(img):  # shared exposure for the rendering and the photograph
        return img / max(float(np.percentile(photo[valid], 99.5)), 1e-9)

    def srgb(x):
        x = np.clip(x, 0, 1)
        return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)

    def panel(img16, label, mask=valid):
        img = (img16 / 257).astype(np.uint8) if img16.dtype == np.uint16 else img16
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, -1)
        img = np.where(mask[..., None], img, 0).astype(np.uint8)
        img = np.ascontiguousarray(img)
        cv2.putText(img, label, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
        return img

    m = maps["beckmann_m"]
    m8 = np.rint(np.clip(np.nan_to_num(m) / 0.6, 0, 1) * 255).astype(np.uint8)
    rough = cv2.applyColorMap(m8, cv2.COLORMAP_VIRIDIS)[..., ::-1]
    panels = [panel(preview("specular_albedo", maps["specular_albedo"]), "(a) specular albedo"),
              panel(preview("specular_normal", maps["specular_normal"]), "(b) specular normal"),
              panel(rough, "(c) Beckmann m (0..0.6)"),
              panel((srgb(tone(rendering)) * 255).astype(np.uint8), "(d) rendering"),
              panel((srgb(tone(photo)) * 255).astype(np.uint8), "(e) photograph", object_mask)]
    write_png(path, np.concatenate(panels, axis=1))
