"""`lightstage process`, `render` and `report` on simulated captures, and every manifest error."""

import base64
import json
import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from lightstage.messages.layouts import even_layout
from lightstage.messages.patterns import pattern_set
from lightstage.nodes.camera.sim.rig import SensorParams, SimRig
from lightstage.nodes.camera.sim.scenes import SimCamera
from lightstage.nodes.roughness.mapfiles import read_maps, fill_unmeasured
from tests.conftest import ROOT
from lightstage.tools.capture_folder import ManifestError, load_folder, process_folder, write_folder

LAYOUT = even_layout()
SENSOR = SensorParams(noise=False)  # 16-bit, DN per unit radiance 1e5


def sim_folder(path, scene="chart", size=512, sensor=SENSOR, patterns=pattern_set("isotropic"), drop=()):
    cam = SimCamera(size, size)
    rig = SimRig("offline", "cam0", cam, LAYOUT, patterns, 16, {"name": scene}, sensor)
    shots = []
    for step, (pol, pat) in enumerate((pol, pat) for pol in ("cross", "parallel") for pat in patterns):
        if (pat, pol) in drop:
            continue
        shots.append((pat, pol, rig.photograph(step, 0, pat, pol),
                      {"exposure_s": sensor.exposure_s, "gain": sensor.gain, "black_level": sensor.black_level,
                       "white_level": sensor.white_level}))
    write_folder(path, shots, session="offline", camera="cam0", layout="even", layout_hash=LAYOUT.hash,
                 patterns=list(patterns), bit_depth=16, intrinsics=cam.K, pose=cam.pose,
                 radiance_scale=sensor.radiance_scale, noise=sensor.noise_model(), scene={"name": scene})
    return rig.scene


def cli(*args, check=True):
    proc = subprocess.run([sys.executable, "-m", "lightstage.tools.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def angle(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, -1)))


@pytest.fixture(scope="module")
def processed(tmp_path_factory):
    d = tmp_path_factory.mktemp("offline")
    scene = sim_folder(d / "capture")
    out = json.loads(cli("process", str(d / "capture"), "--out", str(d / "maps")).stdout)
    maps, side = read_maps(d / "maps" / "offline" / "cam0")
    return scene, maps, side, out, d


def test_process_meets_the_accuracy_targets(processed):
    scene, maps, side, out, _ = processed
    assert out["complete"] and side["complete"] and side["lut_version"]
    th = np.degrees(scene.view_angle())
    iso = scene.mask & ~scene.anisotropic

    def cond(lo, hi, tmax):
        return iso & (scene.m1 >= lo - 1e-9) & (scene.m1 <= hi + 1e-9) & (th <= tmax)

    s = cond(0.1, 0.3, 45)
    assert np.median(angle(maps["specular_normal"][s], scene.normal[s])) <= 0.5
    s = cond(0.1, 0.5, 60)
    assert np.nanmedian(np.abs(maps["beckmann_m"][s] / scene.m1[s] - 1)) <= 0.05
    s = cond(0.1, 0.5, 75)
    assert np.nanmedian(np.abs(maps["specular_albedo_coeff"][s] / scene.specular_albedo[s] - 1)) <= 0.03
    low = iso & (scene.m1 <= 0.05)
    assert (maps["confidence"][low] < 0.5).mean() >= 0.95


def test_process_and_the_roughness_node_share_one_path(processed):
    """The folder's maps equal the pipeline's result on the same photographs, map for map."""
    scene, maps, side, out, d = processed
    result, _, _ = process_folder(d / "capture", None)
    for name, arr in result.maps.items():  # the files: the estimate, with the documented fill where it has none
        assert np.array_equal(maps[name], fill_unmeasured(name, arr).astype(maps[name].dtype)), name


def test_rendering_ground_truth_equals_the_simulators_photograph(tmp_path):
    from lightstage.nodes.camera.sim import make_scene, render_olat
    from lightstage.tools.rendering import olat_emission, render_scene, scene_from_maps, truth_maps
    scene = make_scene("chart", SimCamera(256, 256))
    led = 40
    D, S = render_olat(scene, LAYOUT, led)
    photo = D + S[..., None]
    rendering = render_scene(scene_from_maps(truth_maps(scene), scene.camera.K, scene.camera.pose, mask=scene.mask),
                             LAYOUT, olat_emission(LAYOUT, led))
    assert photo.max() > 0
    assert np.max(np.abs(rendering - photo)) <= 1e-4 * photo.max()


def test_render_cli_against_a_photograph(processed):
    from lightstage.nodes.camera.sim import render_olat
    from lightstage.nodes.roughness.mapfiles import write_exr
    scene, maps, side, out, d = processed
    D, S = render_olat(scene, LAYOUT, 115)
    write_exr(d / "photo.exr", D + S[..., None])
    folder = d / "maps" / "offline" / "cam0"
    res = json.loads(cli("render", str(folder), "--led", "115", "--truth", "--photo", str(d / "photo.exr"),
                         "--out", str(d / "render")).stdout)
    assert res["relative_rmse"] <= 1e-4 and res["psnr_db"] > 80  # ground truth: the photograph itself
    est = json.loads(cli("render", str(folder), "--led", "115", "--photo", str(d / "photo.exr"),
                         "--out", str(d / "render")).stdout)
    assert 0 < est["relative_rmse"] < 0.2 and est["psnr_db"] > 25  # the estimate: close, not exact
    assert (d / "render" / "render_led115_absdiff.exr").exists()
    assert cli("render", str(folder), "--led", "999", check=False).returncode == 1


def test_report_of_a_simulated_session(processed):
    scene, maps, side, out, d = processed
    res = json.loads(cli("report", str(d / "maps" / "offline"), "--out", str(d / "report")).stdout)
    assert res["truth"]["median_normal_error_deg"] < 1.0 and res["validation"]["psnr_db"] > 25
    page = (d / "report" / "report.html").read_text()
    images = [base64.b64decode(m) for m in re.findall(r"data:image/png;base64,([A-Za-z0-9+/=]+)", page)]
    sizes = [cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_UNCHANGED).shape[:2] for b in images]
    h, w = maps["valid"].shape
    assert sizes.count((h, w)) >= 10, sizes  # the maps, truth, errors, rendering and photograph at full size
    assert (480, 640) in sizes  # the plots
    assert "estimated vs true m" in page and "normal error histogram" in page
    sheet = cv2.imread(str(d / "report" / "report.png"))
    assert sheet.shape[:2] == (1000, 1600)


# ------------------------------------------------------------------ manifest errors

@pytest.fixture
def small(tmp_path):
    sim_folder(tmp_path / "c", scene="sphere", size=48)
    return tmp_path / "c"


def edit(folder, fn):
    m = yaml.safe_load((folder / "manifest.yaml").read_text())
    fn(m)
    (folder / "manifest.yaml").write_text(yaml.safe_dump(m))


def test_missing_file(small):
    (small / "q1_parallel.png").unlink()
    with pytest.raises(ManifestError, match=r"frames\[12\]: image file 'q1_parallel.png' does not exist"):
        load_folder(small)


def test_missing_pattern_is_reported_and_the_rest_computed(small, tmp_path):
    edit(small, lambda m: m.update(frames=[f for f in m["frames"] if f["pattern"] != "q2"]))
    with pytest.warns(UserWarning, match="missing photographs: q2/cross, q2/parallel"):
        result, side, cap = process_folder(small, tmp_path / "out")
    assert result.missing == ["q2"] and "beckmann_m" in result.omitted and "specular_normal" in result.maps
    edit(small, lambda m: m.update(frames=[f for f in m["frames"] if f["pattern"] != "full"]))
    with pytest.raises(ManifestError, match="'full' pattern is needed in both polarizations"):
        load_folder(small)


def test_shapes_disagree(small):
    img = cv2.imread(str(small / "x_cross.png"), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(small / "x_cross.png"), img[:40])
    with pytest.raises(ManifestError, match=r"x_cross.png\): image is \(40, 48, 3\), the first one is \(48, 48, 3\)"):
        load_folder(small)


def test_unknown_pattern_id(small):
    edit(small, lambda m: m["frames"][3].update(pattern="q7"))
    with pytest.raises(ManifestError, match=r"frames\[3\] \(z_cross.png\): unknown pattern id 'q7'"):
        load_folder(small)


def test_layout_that_does_not_match(small):
    edit(small, lambda m: m.update(layout="even:150"))
    with pytest.raises(ManifestError, match="has hash .* the manifest says .*not the layout these photographs"):
        load_folder(small)
    edit(small, lambda m: m.update(layout="dodecahedron"))
    with pytest.raises(ManifestError, match="layout 'dodecahedron': unknown layout"):
        load_folder(small)


def test_eight_bit_and_gamma_encoded_input_warn(tmp_path):
    sim_folder(tmp_path / "c8", scene="sphere", size=48,
               sensor=SensorParams(noise=False, bit_depth=8, radiance_scale=8000.0, black_level=0.0))
    import warnings
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        load_folder(tmp_path / "c8")
    texts = [str(w.message) for w in caught]
    assert len(texts) == 14 and all("8-bit image; ratios of gradient photographs need linear" in t for t in texts)
    assert not any("gamma" in t for t in texts)
    # a gamma-encoded 8-bit photograph: mid-tones everywhere
    img = cv2.imread(str(tmp_path / "c8" / "full_cross.png"), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(tmp_path / "c8" / "full_cross.png"), np.full_like(img, 140))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        load_folder(tmp_path / "c8")
    gamma = [str(w.message) for w in caught if "looks gamma-encoded: linearise it first" in str(w.message)]
    assert len(gamma) == 1 and gamma[0].startswith("full_cross.png")


def test_saturated_pixels_are_counted_masked_and_reported(small, tmp_path):
    before = load_folder(small).saturated_pixels  # the sphere's limb already clips a few highlights
    img = cv2.imread(str(small / "full_parallel.png"), cv2.IMREAD_UNCHANGED)
    was = np.any(img[10:14, 20:25] >= 65535, axis=-1).sum()
    img[10:14, 20:25] = 65535
    cv2.imwrite(str(small / "full_parallel.png"), img)
    cap = load_folder(small)
    assert cap.saturated_pixels["full_parallel.png"] == before.get("full_parallel.png", 0) + 20 - was
    result, side, _ = process_folder(small, tmp_path / "out")
    assert np.all(result.maps["flags"][10:14, 20:25] & 1)
    assert np.all(result.maps["confidence"][10:14, 20:25] == 0) and np.all(result.maps["valid"][10:14, 20:25] == 0)
    assert side["saturated_pixels"] == int(np.sum(result.maps["flags"] & 1 > 0))
    proc = cli("process", str(small), "--out", str(tmp_path / "cli"))
    total = sum(cap.saturated_pixels.values())
    assert f"{total} saturated pixel readings in {len(cap.saturated_pixels)} photographs" in proc.stderr


def test_bad_manifest_fields(small):
    edit(small, lambda m: m["camera_model"].update(pose=[1, 2, 3]))
    with pytest.raises(ManifestError, match="camera_model.pose: needs 16 values"):
        load_folder(small)
    proc = cli("process", str(small), check=False)
    assert proc.returncode == 2 and "camera_model.pose: needs 16 values" in proc.stderr


# ------------------------------------------------------------------ a measured rig, a foreign rig's emission

def _foreign_folder(folder, world_layout, lights, sent_levels=None, believed=LAYOUT):
    """A capture folder of a sphere lit by ``world_layout`` (the lights as they are) with the levels compiled
    for ``believed`` (or ``sent_levels``, pattern -> levels, what the rig really drove)."""
    from lightstage.nodes.camera.sim.rig import SimTruth

    patterns = pattern_set("isotropic")
    cam = SimCamera(64, 64)
    sim = SimRig("foreign", "cam0", cam, believed, patterns, 16, {"name": "sphere"}, SENSOR,
                 SimTruth(world_layout, lights))
    shots = [(pat, pol, sim.photograph(step, 0, pat, pol, None if sent_levels is None else sent_levels[pat]),
              {"exposure_s": SENSOR.exposure_s, "gain": SENSOR.gain, "black_level": SENSOR.black_level,
               "white_level": SENSOR.white_level})
             for step, (pol, pat) in enumerate((pol, pat) for pol in ("cross", "parallel") for pat in patterns)]
    write_folder(folder, shots, session="foreign", camera="cam0", layout="even", layout_hash=LAYOUT.hash,
                 patterns=list(patterns), bit_depth=16, intrinsics=cam.K, pose=cam.pose,
                 radiance_scale=SENSOR.radiance_scale, noise=SENSOR.noise_model(), scene={"name": "sphere"})
    return sim.scene, patterns


def _errors(folder, scene, edit_fn=None):
    if edit_fn:
        edit(folder, edit_fn)
    result, side, _ = process_folder(folder, None)
    maps = result.maps
    v = maps["valid"].astype(bool) & scene.mask
    sig = (np.linalg.norm(maps["specular_normal"], axis=-1) > 0.5) & scene.mask  # estimated, valid or not
    return (float(np.nanmedian(np.abs(maps["beckmann_m"][sig] / scene.m1[sig] - 1))),
            float(np.median(angle(maps["specular_normal"][sig], scene.normal[sig]))),
            float(v.sum() / scene.mask.sum())), side


def test_manifest_rig_decodes_on_the_measured_layout(tmp_path):
    """LEDs up to 3 deg off the layout on paper, gains 30 % off, two dead; the patterns compiled for the
    measured rig file (what the light controller does with `rig:`). With the rig file in the manifest the
    folder decodes on the measured layout (the sidecar says which rig); decoded on the paper layout instead,
    the compensated patterns are nearly as good (measured: m 2.0 % vs 1.9 %, normals 0.51 vs 0.52 deg): what
    calibration buys is mostly in compiling the patterns (``lightstage demo calibration`` shows the graph)."""
    from lightstage.messages.rig import from_layout
    from lightstage.nodes.camera.sim.perturb import perturbed_rig
    from lightstage.nodes.camera.sim.render import Lights

    truth = perturbed_rig(from_layout(LAYOUT), seed=3, cameras=False)
    lights = Lights(None, tuple(truth.center), truth.channel_gains)  # distant: the sphere is 1 m across
    scene, _ = _foreign_folder(tmp_path / "c", truth.layout(), lights, believed=truth.layout())
    truth.save(tmp_path / "c" / "rig.yaml")
    paper, _ = _errors(tmp_path / "c", scene)
    measured, side = _errors(tmp_path / "c", scene,
                             lambda m: (m.pop("layout"), m.pop("layout_hash"), m.update(rig="rig.yaml")))
    assert side["rig"]["hash"] == truth.hash and side["layout_hash"] == truth.layout().hash
    assert measured[0] < 0.025 and measured[1] < 0.65 and measured[2] > 0.6  # measured 1.9 %, 0.52 deg, 72 %
    assert measured[0] < paper[0], (measured, paper)


def test_manifest_emission_decodes_a_foreign_rigs_own_drive(tmp_path):
    """A foreign rig drives the patterns through its own curve (levels^1.3, as PWM drivers with a gamma do):
    decoded as if it had shown the levels it was given, the maps are far off; with its `emission:` table
    much less so (a bent gradient is not the gradient: the three-pattern decoder recovers what it can)."""
    from lightstage.messages.patterns import compile_program
    from lightstage.nodes.camera.sim.render import Lights

    patterns = pattern_set("isotropic")
    prog = compile_program(LAYOUT, patterns, 16)
    bent = np.rint((prog.levels / 65535.0) ** 1.3 * 65535).astype(np.uint16)
    scene, _ = _foreign_folder(tmp_path / "c", LAYOUT, Lights(), {p: bent[i] for i, p in enumerate(patterns)})
    shown = bent / 65535.0 * LAYOUT.gains / prog.scale
    assumed, _ = _errors(tmp_path / "c", scene)
    exact, _ = _errors(tmp_path / "c", scene, lambda m: m.update(emission={p: shown[i].tolist()
                                                                            for i, p in enumerate(patterns)}))
    # measured: assumed m 28 %, normals 8.2 deg; with the emission 11 %, 2.0 deg
    assert exact[0] < assumed[0] / 2 and exact[1] < assumed[1] / 3


def test_a_missing_photograph_is_named_not_a_traceback(processed):
    _, _, _, _, d = processed
    maps = d / "maps" / "offline" / "cam0"
    for verb in (["render", str(maps), "--led", "3"], ["report", str(maps)]):
        out = cli(*verb, "--photo", str(d / "missing.exr"), check=False)
        assert out.returncode == 2 and "missing.exr: cannot read image" in out.stderr, out.stderr
        assert "Traceback" not in out.stderr
    assert cli("--version").stdout.startswith("lightstage ")


def test_processing_reports_its_stages_in_order_and_bars_draw_them(small, tmp_path):
    """`process` shows progress: the photographs read, the table, the compiled kernel made ready (the first
    estimate of a process only), the estimate's tiles and the maps written, each stage from 0 or 1 up to its
    total (the numbers the terminal bars and the nodes' events show)."""
    import io

    from lightstage.tools.capture_folder import process_folder
    from lightstage.tools.progress import StageBars
    heard = []
    process_folder(small, tmp_path / "maps", progress=lambda *a: heard.append(a))
    stages = list(dict.fromkeys(stage for stage, _, _ in heard))
    assert stages in (["read", "table", "estimate", "write"], ["read", "table", "kernel", "estimate", "write"]), stages
    for stage in stages:
        seen = [(d, t) for s, d, t in heard if s == stage]
        assert seen[-1][0] == seen[-1][1] and all(0 <= d <= t for d, t in seen), (stage, seen)
    out = io.StringIO()
    with StageBars("process", stream=out, enabled=True) as bars:
        for args in heard:
            bars(*args)
    drawn = out.getvalue()
    assert all(f"process {s}" in drawn for s in stages) and "100%" in drawn
    quiet = io.StringIO()
    with StageBars("process", stream=quiet) as bars:  # not a terminal: nothing drawn
        bars("read", 1, 2)
    assert quiet.getvalue() == ""


def test_processing_separates_with_the_separator_nodes_compiled_pass(small, tmp_path):
    """Offline separation takes the live separator's path (its compiled pass, equal to numpy's to the bit), not
    numpy's: in a process of its own, so that no other test made the pass ready first."""
    code = ("import sys; from pathlib import Path\n"
            "from lightstage.nodes.separator import fused\n"
            "from lightstage.tools.capture_folder import process_folder\n"
            "assert not fused.ready()\n"
            "process_folder(Path(sys.argv[1]), Path(sys.argv[2]))\n"
            "print(fused.ready())\n")
    proc = subprocess.run([sys.executable, "-c", code, str(small), str(tmp_path / "maps")], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split()[-1] == "True"


def test_map_files_hold_no_nan_say_their_colour_space_and_preview_only_what_was_measured(processed):
    """The documented fill policy, colour metadata and clean previews (nodes/roughness/mapfiles.py)."""
    import OpenEXR

    from lightstage.nodes.roughness.estimate import FLAGS
    from lightstage.nodes.roughness.mapfiles import REC709
    scene, maps, side, out, d = processed
    result, _, _ = process_folder(d / "capture", None)
    folder = d / "maps" / "offline" / "cam0"
    for name, arr in result.maps.items():
        if arr.dtype.kind != "f":
            continue
        got = maps[name]
        assert np.isfinite(got).all(), name
        had = np.isfinite(arr)
        assert np.array_equal(got[had], arr[had]), name  # finite estimates are written as they are
    n = result.maps["specular_normal"]
    none = ~np.isfinite(n).all(axis=-1)
    assert none.any() and np.all(maps["specular_normal"][none] == [0, 0, 1])
    assert np.all(maps["beckmann_m"][~np.isfinite(result.maps["beckmann_m"])] == 0)
    assert "no NaN" in side["conventions"]["unmeasured"]

    with OpenEXR.File(str(folder / "diffuse_albedo.exr")) as f:  # the simulator's colour space, stated
        h = f.header()
        assert np.allclose(h["chromaticities"], REC709) and "Rec.709" in h["lightstage_colour_space"]
    with OpenEXR.File(str(folder / "specular_normal.exr")) as f:
        assert "chromaticities" not in f.header()  # data, not colour

    background = (maps["flags"] & FLAGS["no_signal"]) != 0
    valid = maps["valid"].astype(bool)
    assert background.any() and (~valid & ~background).any()
    albedo_png = cv2.imread(str(folder / "diffuse_albedo.png"), cv2.IMREAD_UNCHANGED)
    m_png = cv2.imread(str(folder / "beckmann_m.png"), cv2.IMREAD_UNCHANGED)
    assert np.all(albedo_png[background] == 0) and albedo_png[~background].any()
    assert np.all(m_png[~valid] == 0)
    white = side["previews"]["diffuse_albedo"]["white"]
    assert side["previews"]["beckmann_m"] == {"encoding": "linear value / white", "white": 1.0}
    assert white == pytest.approx(np.percentile(maps["diffuse_albedo"][~background & (maps["diffuse_albedo"] > 0)
                                                                     .all(-1)], 99.5), rel=0.05)


def test_dcc_textures(small, tmp_path):
    """--textures: a metallic-roughness material's textures, each checked against the maps it comes from."""
    out = json.loads(cli("process", str(small), "--out", str(tmp_path / "m"), "--textures").stdout)
    folder = Path(out["folder"])
    maps, side = read_maps(folder)
    tex = folder / "textures"
    assert set(side["textures"]) == {"base_color", "roughness", "specular", "normal_object_gl", "normal_tangent_gl"}
    valid = maps["valid"].astype(bool)
    assert valid.sum() > 50

    def load(name):
        img = cv2.imread(str(tex / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        img = img[..., ::-1] if img.ndim == 3 else img
        return img.astype(np.float64) / 65535

    rough = load("roughness")
    alpha = maps["ggx_alpha"]
    measured = valid & (alpha > 0)  # (a valid pixel can lack alpha: 0 in the file)
    assert np.allclose(rough[measured], np.sqrt(np.clip(alpha[measured], 0, 1)), atol=1e-4)
    assert np.allclose(rough[~measured], np.median(np.sqrt(alpha[measured])), atol=0.02)  # a neutral fill
    n_obj = load("normal_object_gl") * 2 - 1
    assert np.allclose(n_obj[valid], maps["specular_normal"][valid], atol=2e-4)
    # tangent space of the image plane: the camera of sim_folder looks down world -z from +z, so x right and
    # y up are the world's, and a normal facing the camera is (0, 0, 1)
    n_tan = load("normal_tangent_gl") * 2 - 1
    assert np.allclose(n_tan[valid], maps["specular_normal"][valid], atol=2e-4)
    assert np.all(np.isfinite(load("base_color")))


def test_maps_written_on_threads_are_the_files_written_on_one(small, tmp_path):
    """``write_maps`` writes the maps on a thread pool: the same bytes in every file and the same sidecar as one
    thread writes, and the ``write`` stage counts every map once, up to all of them."""
    from lightstage.nodes.roughness.mapfiles import write_maps

    result, side, _ = process_folder(small, None)
    docs, heard = {}, {}
    for workers in (1, 3):
        heard[workers] = []
        docs[workers] = write_maps(tmp_path / str(workers), result.maps, side, workers=workers,
                                   progress=lambda *a, w=workers: heard[w].append(a))
    names = sorted(p.name for p in (tmp_path / "1").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "3").iterdir()) and len(names) > len(result.maps)
    for name in names:
        assert (tmp_path / "1" / name).read_bytes() == (tmp_path / "3" / name).read_bytes(), name
    assert docs[1] == docs[3]
    n = len(result.maps)
    for seen in heard.values():
        assert [d for _, d, _ in seen] == list(range(1, n + 1)) and {s for s, _, t in seen} == {"write"}


def test_maps_in_another_exr_compression_read_back_the_same_and_say_it(small, tmp_path):
    """Every offered compression is lossless: each EXR reads back the map ZIP's reads back, its header names the
    compression chosen, and the sidecar says it."""
    import OpenEXR

    from lightstage.nodes.roughness.mapfiles import compression_constant, read_exr, write_maps

    result, side, _ = process_folder(small, None)
    zipped = write_maps(tmp_path / "zip", result.maps, side)
    assert zipped["conventions"]["exr"].startswith("float32, ZIP;")
    exrs = {k: e["exr"] for k, e in zipped["files"].items() if "exr" in e}
    for compression in ("rle", "none", "htj2k"):
        other = write_maps(tmp_path / compression, result.maps, side, exr_compression=compression)
        assert exrs and exrs == {k: e["exr"] for k, e in other["files"].items() if "exr" in e}
        for name, file in exrs.items():
            a, b = read_exr(tmp_path / "zip" / file), read_exr(tmp_path / compression / file)
            assert a.dtype == b.dtype == np.float32 and np.array_equal(a, b), (compression, name)
            with OpenEXR.File(str(tmp_path / compression / file)) as f:
                assert f.header()["compression"] == compression_constant(compression), (compression, name)
        assert other["conventions"]["exr"].startswith(f"float32, {compression.upper()};")


def test_an_unknown_exr_compression_is_refused_before_any_file(tmp_path):
    from lightstage.nodes.roughness.mapfiles import write_maps
    from lightstage.nodes.roughness.spec import SPEC
    from lightstage.nodes.runtime.spec import ParamError

    with pytest.raises(ValueError, match=r"EXR compression 'b44' is not one of zip, rle, none, zstd, htj2k"):
        write_maps(tmp_path / "maps", {}, {}, exr_compression="b44")
    assert not (tmp_path / "maps").exists()
    with pytest.raises(ParamError, match="exr_compression"):
        SPEC.params["exr_compression"].check("exr_compression", "b44")
