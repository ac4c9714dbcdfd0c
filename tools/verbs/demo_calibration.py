"""`lightstage demo calibration`: the whole rig calibration on a simulated rig that is not the one on paper.

1. ``calibrate init`` writes the rig on paper (156 LEDs, two cameras);
2. the simulated world is that rig perturbed (``nodes/camera/sim/perturb.py``:
   LEDs moved up to 3 deg, gains and colours off by up to 30 %, two dead LEDs,
   lens distortion, cameras off their nominal intrinsics and poses, leaky
   polarizers), written to ``truth.yaml`` and given only to the simulated cameras;
3. on ``launch/calibration_sim.yaml``: ``calibrate cameras``, ``lights``,
   ``gains``, ``leaks``, each through the CLI as a lab runs them;
4. the calibrated and the nominal rig files, each on a fresh graph: ``calibrate
   check`` and the maps of a small test sphere against the simulator's ground
   truth, with the sensor's noise and without; and, as the floor no calibration
   can beat, the truth rig file itself (what is left is the estimator's own
   error on this irregular layout, the sensor's noise and the parallax within
   the sphere).

Prints one JSON line: what each calibration measured against the truth, and
the maps of both rig files side by side.
"""

from __future__ import annotations

import json
import secrets
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from .common import fail, resolve_launch_file

CAMERAS = {"cam0": "0,0,1.0", "cam1": "-0.34,0.12,0.93"}
# a small sphere at the subject centre: the estimator takes light directions from the centre, so a point
# d from it sees each LED up to d / R rad off (parallax, a documented limit); 1 cm keeps that small
TEST_SCENE = {"name": "sphere", "radius": 0.01, "m": 0.2}


def say(text: str) -> None:
    print(f"[demo calibration] {text}", file=sys.stderr, flush=True)


def _cli(*args, timeout_s: float = 3600.0) -> dict:
    cmd = [sys.executable, "-m", "lightstage.tools.cli", *map(str, args)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    if proc.returncode not in (0, 1) or not proc.stdout.strip():
        raise RuntimeError(f"`lightstage {' '.join(map(str, args))}` failed ({proc.returncode}): "
                           f"{proc.stderr.strip()[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


class Graph:
    """A launched graph for the length of a ``with`` block."""

    def __init__(self, out: Path, label: str, args: list[str]):
        self.id = f"calib-{label}-{secrets.token_hex(2)}"
        self.log = out / f"graph-{label}.log"
        self.cmd = [sys.executable, "-m", "lightstage.tools.cli", "launch", "--id", self.id,
                    str(resolve_launch_file("calibration_sim")), *args]

    def __enter__(self):
        from .demo import _wait_for_graph
        self.fh = open(self.log, "w")
        self.proc = subprocess.Popen(self.cmd, stdout=self.fh, stderr=subprocess.STDOUT, start_new_session=True)
        client = _wait_for_graph(self.id, self.proc, timeout_s=60.0)
        client.wait_ready(60.0)
        self.client = client
        return self

    def __exit__(self, *exc):
        from .demo import _stop
        if self.proc.poll() is None:
            _stop(self.proc)
        self.fh.close()


def run(args) -> int:
    from lightstage.messages.rig import load_rig
    from lightstage.nodes.camera.sim.perturb import perturbed_rig
    from lightstage.tools.client import GraphError

    t0 = time.monotonic()
    out = Path(args.out).resolve()
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    rig_path, nominal_path, truth_path = out / "rig.yaml", out / "nominal.yaml", out / "truth.yaml"
    w, h = args.width, args.height
    init = ["calibrate", "init", nominal_path, "--layout", "even"]
    for name, eye in CAMERAS.items():
        init += ["--camera", name, "--size", f"{w}x{h}", "--focal-px", 2.5 * w, f"--eye={eye}"]
    try:
        _cli(*init)
    except RuntimeError as exc:
        return fail(str(exc))
    nominal = load_rig(nominal_path)
    perturbed_rig(nominal, seed=args.seed).save(truth_path)
    shutil.copy(nominal_path, rig_path)
    say(f"nominal rig {nominal_path.name}, simulated truth {truth_path.name} (seed {args.seed})")
    common = [f"truth:={truth_path}", f"recordings:={out / 'recordings'}"]
    fine = [f"supersample:={args.supersample}"]  # sub-pixel targets: board corners, highlights
    coarse = ["supersample:=2"]  # the check and the test sphere
    steps = {}
    try:
        with Graph(out, "calibrate", [f"rig:={rig_path}", f"output_dir:={out / 'maps-calibrating'}", *common,
                                      *fine]) as g:
            say("cameras: ChArUco board views")
            steps["cameras"] = _cli("calibrate", "cameras", rig_path, "--graph", g.id, "--views", args.views)
            say("lights: the fixture under each LED (this is the long one)")
            steps["lights"] = _cli("calibrate", "lights", rig_path, "--graph", g.id)
        rec = steps["lights"]["recording"]
        for verb in ("gains", "leaks"):
            say(f"{verb}: from the same recording")
            steps[verb] = _cli("calibrate", verb, rig_path, "--recording", rec)
        from .capture import capture
        test_setup = {"pattern_set": "isotropic", "polarizations": ["cross", "parallel"], "scene": TEST_SCENE}
        results = {}
        for label, path in (("calibrated", rig_path), ("nominal", nominal_path), ("truth", truth_path)):
            say(f"{label} rig file: check and a test sphere")
            with Graph(out, label, [f"rig:={path}", f"output_dir:={out / ('maps-' + label)}", *common,
                                    *coarse]) as g:
                check = _cli("calibrate", "check", path, "--graph", g.id, "-o", out / f"check-{label}.json") \
                    if label != "truth" else None
                cap = capture(g.client, maps=True, timeout_s=args.timeout, setup=test_setup)
            # and noise-free, as the accuracy table is measured: what is left is the rig file's doing
            with Graph(out, label + "-clean", [f"rig:={path}", f"output_dir:={out / ('maps-clean-' + label)}",
                                               *common, *coarse, "noise:=false"]) as g:
                clean = capture(g.client, maps=True, timeout_s=args.timeout, setup=test_setup)
            results[label] = {"check": _check_summary(check) if check else None,
                              "test_sphere": _patch_accuracy(cap, truth_path),
                              "test_sphere_noise_free": _patch_accuracy(clean, truth_path)}
    except (RuntimeError, GraphError, subprocess.TimeoutExpired, OSError) as exc:
        return fail(f"demo calibration failed: {exc}")
    report = {"demo": "calibration", "folder": str(out), "seed": args.seed,
              "measured_vs_truth": compare_rigs(load_rig(rig_path), nominal, load_rig(truth_path)),
              "maps": results, "steps": {k: {kk: v[kk] for kk in v if kk not in ("rig", "hash")}
                                         for k, v in steps.items()},
              "total_s": round(time.monotonic() - t0, 1)}
    (out / "report.json").write_text(json.dumps(report, indent=1))
    say(f"report: {out / 'report.json'}")
    print(json.dumps({k: report[k] for k in ("demo", "folder", "measured_vs_truth", "maps", "total_s")}))
    return 0


def _check_summary(check: dict) -> dict:
    keys = ("chrome_normal_median_deg", "white_normal_median_deg", "white_albedo_spread", "white_colour_spread")
    return {"healthy": check["healthy"], "cameras": {c["camera"]: {k: c.get(k) for k in keys + ("failed",)}
                                                    for c in check["cameras"]}}


def _angle(a, b):
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)))


def _patch_accuracy(cap: dict, truth_path: Path) -> dict:
    """Maps of the test sphere against the simulator's ground truth, per camera (in the true camera)."""
    from lightstage.messages.rig import load_rig
    from lightstage.nodes.camera.sim.scenes import SimCamera, make_scene
    from lightstage.nodes.roughness.mapfiles import read_maps

    truth = load_rig(truth_path)
    out = {}
    for cam, info in cap.get("maps", {}).items():
        maps, _ = read_maps(Path(info["folder"]))
        tc = truth.cameras[cam]
        sim_cam = SimCamera(tc.size[0], tc.size[1], intrinsics=tc.intrinsics, pose_rows=tc.pose,
                            distortion=tc.distortion)
        opts = {k: v for k, v in TEST_SCENE.items() if k != "name"}
        gt = make_scene(TEST_SCENE["name"], sim_cam, **opts)
        valid = maps["valid"].astype(bool) & gt.mask
        n = maps["specular_normal"][valid].astype(np.float64)
        nd = maps["diffuse_normal"][valid].astype(np.float64)
        m_rel = np.abs(maps["beckmann_m"][valid] / gt.m1[valid] - 1)
        a = maps["diffuse_albedo"][valid].astype(np.float64)
        a_gt = gt.diffuse_albedo[valid].astype(np.float64)
        out[cam] = {"valid_pixels": int(valid.sum()),
                    "specular_normal_median_deg": round(float(np.median(_angle(n, gt.normal[valid]))), 4),
                    "diffuse_normal_median_deg": round(float(np.median(_angle(nd, gt.normal[valid]))), 4),
                    "m_relative_median": round(float(np.nanmedian(m_rel)), 4),
                    "diffuse_albedo_relative_median": round(float(np.median(np.abs(a / a_gt - 1))), 4)}
    return out


def compare_rigs(measured, nominal, truth) -> dict:
    """Nominal and measured rig files against the truth, as the issue's table reports them."""
    def dirs_err(rig):
        return _angle(rig.directions, truth.directions)

    lights_cal = measured.calibrations.get("lights", {})
    gains_cal = measured.calibrations.get("gains", {})
    n = truth.n
    seen = np.ones(n, bool)
    seen[list(lights_cal.get("unmeasured", [])) + list(lights_cal.get("dark", []))] = False
    weighed = truth.present.copy()
    weighed[list(gains_cal.get("unmeasured", []))] = False
    out = {"lights": {"measured": int(seen.sum()), "of": n}, "gains": {"measured": int((weighed & truth.present).sum())},
           "cameras": {}, "leaks": {}}
    for label, rig in (("nominal", nominal), ("calibrated", measured)):
        e = dirs_err(rig)[seen]
        out["lights"][label] = {"direction_median_deg": round(float(np.median(e)), 4),
                                "direction_max_deg": round(float(np.max(e)), 4)}
        use = weighed & truth.present
        g = rig.channel_gains[use] / rig.channel_gains[use].mean(axis=0)
        tg = truth.channel_gains[use] / truth.channel_gains[use].mean(axis=0)
        ge = np.abs(g / tg - 1)
        out["gains"][label] = {"median": round(float(np.median(ge)), 4), "max": round(float(np.max(ge)), 4),
                               "dead": np.flatnonzero(~rig.present).tolist()}
    out["gains"]["truth_dead"] = np.flatnonzero(~truth.present).tolist()
    out["lights"]["unmeasured"] = lights_cal.get("unmeasured", [])  # behind the balls as every camera sees them
    for name, tc in truth.cameras.items():
        row = {}
        for label, rig in (("nominal", nominal), ("calibrated", measured)):
            c = rig.cameras[name]
            intr = np.abs(np.asarray(c.intrinsics) / np.asarray(tc.intrinsics) - 1)
            R = c.pose_matrix[:3, :3].T @ tc.pose_matrix[:3, :3]
            rot = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
            pos = np.linalg.norm(c.pose_matrix[:3, 3] - tc.pose_matrix[:3, 3]) * 1e3
            row[label] = {"intrinsics_max_relative": round(float(intr.max()), 5), "rotation_deg": round(float(rot), 4),
                          "position_mm": round(float(pos), 3)}
            out["leaks"].setdefault(name, {})[label] = {"specular": c.specular_leak, "diffuse": c.diffuse_leak}
        row["rms_px"] = (measured.calibrations.get("cameras", {}).get("cameras", {}).get(name) or {}).get("rms_px")
        out["cameras"][name] = row
        out["leaks"][name]["truth"] = {"specular": tc.specular_leak, "diffuse": tc.diffuse_leak}
    return out
