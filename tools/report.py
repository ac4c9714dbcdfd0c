"""A capture report: one self-contained HTML page (images embedded) and a PNG sheet.

For every maps folder: the maps; for a simulated capture the ground truth
beside them, error maps, the histogram of normal errors and estimated
against true m (coloured by confidence); the validation rendering against
the photograph (the simulator's, for a simulated capture; one given with
``photo`` otherwise); the capture's metadata. One file to open to see
whether a capture worked.
"""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import numpy as np

SHEET_DPI = 100
SHEET_SIZE_IN = (16, 10)  # the PNG sheet: 1600 x 1000 pixels
PLOT_SIZE_IN = (6.4, 4.8)  # each plot of the page: 640 x 480 pixels


def _png(img: np.ndarray) -> bytes:
    import cv2
    if img.ndim == 3:
        img = img[..., ::-1]
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
    if not ok:
        raise OSError("PNG encoding failed")
    return buf.tobytes()


def _fig_png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=SHEET_DPI)
    return buf.getvalue()


def _uri(data: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(data).decode()


def _angle(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, -1)))


def _to8(img16: np.ndarray) -> np.ndarray:
    return (img16 / 257).astype(np.uint8) if img16.dtype == np.uint16 else img16


def analyse(folder: Path, photo: np.ndarray | None = None) -> dict:
    """Everything the report shows, as arrays and numbers."""
    from lightstage.messages.layouts import Layout
    from lightstage.nodes.roughness.mapfiles import read_maps
    from lightstage.tools.rendering import compare, nearest_led, olat_emission, render_scene, scene_from_maps, simulated_truth

    maps, side = read_maps(folder)
    K = np.asarray(side["intrinsics"]).reshape(3, 3)
    pose = np.asarray(side["pose"]).reshape(4, 4)
    layout = Layout.from_dict(side["layout"])
    truth = simulated_truth(side)
    valid = maps["valid"].astype(bool)
    out = {"maps": maps, "sidecar": side, "valid": valid, "truth": truth}
    led = nearest_led(layout, [-0.45, 0.5, 0.75])
    emission = olat_emission(layout, led)
    if "specular_normal" in maps and "beckmann_m" in maps:
        out["rendering"] = render_scene(scene_from_maps(maps, K, pose, mask=valid), layout, emission)
        out["led"] = led
    if truth is not None:
        ok = valid & truth.mask
        out["truth_mask"] = truth.mask
        if "specular_normal" in maps:
            err = np.full(valid.shape, np.nan)
            err[truth.mask] = _angle(maps["specular_normal"][truth.mask], truth.normal[truth.mask])
            out["normal_error"] = err
        if "beckmann_m" in maps:
            rel = np.full(valid.shape, np.nan)
            rel[truth.mask] = maps["beckmann_m"][truth.mask] / truth.m1[truth.mask] - 1
            out["m_error"] = rel
        stats = {"valid_fraction_of_object": float(ok.sum() / max(truth.mask.sum(), 1))}
        if "normal_error" in out and ok.any():
            stats["median_normal_error_deg"] = float(np.nanmedian(out["normal_error"][ok]))
        if "m_error" in out and ok.any():
            stats["median_relative_m_error"] = float(np.nanmedian(np.abs(out["m_error"][ok])))
        out["truth_stats"] = stats
        if photo is None and "rendering" in out:
            photo = render_scene(truth, layout, emission)
    if photo is not None and "rendering" in out:
        out["photo"] = photo
        out["validation"] = compare(out["rendering"], photo, valid)
    return out


def _panels(a: dict) -> list[tuple[str, np.ndarray]]:
    """Map previews at the maps' resolution: (title, uint8 image)."""
    import cv2
    from lightstage.nodes.roughness.mapfiles import preview
    from lightstage.nodes.roughness.estimate import FLAGS
    maps = a["maps"]
    # where there is any signal at all: the background is noise, not a map
    signal = (maps["flags"] & (FLAGS["no_signal"] | FLAGS["low_signal"])) == 0 if "flags" in maps else \
        np.ones(a["valid"].shape, bool)

    def masked(img):
        return np.where(signal[..., None] if img.ndim == 3 else signal, img, 0).astype(np.uint8)

    panels = []
    for name in ("specular_albedo", "diffuse_albedo", "specular_normal", "diffuse_normal"):
        if name in maps:
            panels.append((name.replace("_", " "), masked(_to8(preview(name, maps[name])))))
    for name, vmax in (("beckmann_m", 0.6), ("sigma", 0.6), ("confidence", 1.0)):
        if name in maps:
            v = np.rint(np.clip(np.nan_to_num(maps[name]) / vmax, 0, 1) * 255).astype(np.uint8)
            panels.append((f"{name.replace('_', ' ')} (0..{vmax})",
                           masked(cv2.applyColorMap(v, cv2.COLORMAP_VIRIDIS)[..., ::-1].copy())))
    if "tangent" in maps:
        panels.append(("tangent", masked(_to8(preview("tangent", maps["tangent"])))))
    t = a["truth"]
    if t is not None:
        panels.append(("true normal", _to8(preview("specular_normal", t.normal.astype(np.float32)))))
        v = np.rint(np.clip(t.m1 / 0.6, 0, 1) * 255).astype(np.uint8)
        panels.append(("true Beckmann m (0..0.6)", np.where(t.mask[..., None], cv2.applyColorMap(
            v, cv2.COLORMAP_VIRIDIS)[..., ::-1], 0).astype(np.uint8)))
        for key, title, vmax in (("normal_error", "normal error (0..5 deg)", 5.0),
                                 ("m_error", "|m error| (0..25 %)", 0.25)):
            if key in a:
                v = np.rint(np.clip(np.abs(np.nan_to_num(a[key])) / vmax, 0, 1) * 255).astype(np.uint8)
                panels.append((title, np.where(t.mask[..., None], cv2.applyColorMap(
                    v, cv2.COLORMAP_INFERNO)[..., ::-1], 0).astype(np.uint8)))
    if "rendering" in a:
        peak = float(np.percentile(a["photo"][a["valid"]], 99.5)) if "photo" in a and a["valid"].any() else \
            float(np.nanmax(a["rendering"])) or 1.0
        for key, title in (("rendering", f"rendering, LED {a.get('led')}"), ("photo", "photograph")):
            if key in a:
                x = np.clip(a[key] / max(peak, 1e-9), 0, 1)
                x = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
                panels.append((title, (x * 255).astype(np.uint8)))
    return panels


def _plots(a: dict) -> list[tuple[str, object]]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    figs = []
    t = a["truth"]
    if t is not None and "normal_error" in a:
        ok = a["valid"] & t.mask
        fig, ax = plt.subplots(figsize=PLOT_SIZE_IN)
        ax.hist(a["normal_error"][ok], bins=np.linspace(0, 5, 51), color="#3572b0")
        ax.set_xlabel("specular normal error (deg), valid pixels")
        ax.set_ylabel("pixels")
        ax.set_title(f"median {np.nanmedian(a['normal_error'][ok]):.3f} deg" if ok.any() else "no valid pixel")
        fig.tight_layout()
        figs.append(("normal error histogram", fig))
    if t is not None and "beckmann_m" in a["maps"]:
        fig, ax = plt.subplots(figsize=PLOT_SIZE_IN)
        sel = t.mask & a["valid"] & (a["maps"]["beckmann_m"] > 0)  # unmeasured pixels hold 0 in the files
        rng = np.random.default_rng(0)
        idx = np.flatnonzero(sel.ravel())
        idx = rng.choice(idx, min(len(idx), 20000), replace=False) if len(idx) else idx
        sc = ax.scatter(t.m1.ravel()[idx], a["maps"]["beckmann_m"].ravel()[idx], s=2,
                        c=a["maps"]["confidence"].ravel()[idx], cmap="viridis", vmin=0, vmax=1)
        lim = [0.01, 1.0]
        ax.plot(lim, lim, "k--", lw=0.8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlim(lim)
        ax.set_ylim(lim)
        ax.set_xlabel("true Beckmann m")
        ax.set_ylabel("estimated Beckmann m")
        fig.colorbar(sc, ax=ax, label="confidence")
        fig.tight_layout()
        figs.append(("estimated vs true m", fig))
    return figs


def _sheet(a: dict, panels, title: str):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n = len(panels)
    cols = 5
    rows = max(1, -(-n // cols))
    fig, axes = plt.subplots(rows, cols, figsize=SHEET_SIZE_IN, dpi=SHEET_DPI)
    for ax in np.ravel(axes):
        ax.axis("off")
    for ax, (name, img) in zip(np.ravel(axes), panels):
        ax.imshow(img, cmap="gray" if img.ndim == 2 else None, vmin=0, vmax=255)
        ax.set_title(name, fontsize=9)
    fig.suptitle(title, fontsize=11)
    return fig


def build_report(folder: Path, out: Path | None = None, photo: np.ndarray | None = None) -> dict:
    """Write ``report.html`` and ``report.png`` for a maps folder; returns their paths and the numbers."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    out = Path(out) if out else folder
    out.mkdir(parents=True, exist_ok=True)
    a = analyse(folder, photo)
    side = a["sidecar"]
    title = f"session {side['session']}, camera {side['camera']}"
    panels = _panels(a)
    plots = _plots(a)
    sheet = _sheet(a, panels, title)
    sheet_png = _fig_png(sheet)
    (out / "report.png").write_bytes(sheet_png)
    plt.close(sheet)
    numbers = {"summary": side.get("summary", {}), "truth": a.get("truth_stats"), "validation": a.get("validation")}
    meta = {k: side.get(k) for k in ("session", "camera", "layout_name", "lights", "layout_hash", "pattern_set",
                                     "bit_depth", "lut_version", "units", "complete", "missing_patterns",
                                     "omitted_maps", "saturated_pixels", "estimate_s", "software", "scene",
                                     "calibration")}
    parts = [f"<!doctype html><meta charset='utf-8'><title>{html.escape(title)}</title>",
             "<style>body{font-family:sans-serif;margin:24px;background:#fafafa}"
             "figure{display:inline-block;margin:6px;text-align:center}figcaption{font-size:12px}"
             "table{border-collapse:collapse}td{border:1px solid #ccc;padding:3px 8px;font-size:13px}</style>",
             f"<h1>{html.escape(title)}</h1>"]
    verdict = []
    if not side.get("complete", True):
        verdict.append(f"incomplete: missing patterns {', '.join(side.get('missing_patterns', []))}")
    vf = side.get("summary", {}).get("valid_fraction")
    if vf is not None:
        verdict.append(f"{100 * vf:.1f} % of the pixels valid")
    if a.get("truth_stats"):
        ts = a["truth_stats"]
        verdict.append(f"against the simulator's truth: median normal error "
                       f"{ts.get('median_normal_error_deg', float('nan')):.3f} deg, median |m error| "
                       f"{100 * ts.get('median_relative_m_error', float('nan')):.2f} %")
    if a.get("validation"):
        v = a["validation"]
        verdict.append(f"validation rendering: PSNR {v['psnr_db']} dB, relative RMSE {v['relative_rmse']}")
    parts.append("<p><b>" + html.escape("; ".join(verdict)) + "</b></p><h2>Maps</h2>")
    for name, img in panels:
        parts.append(f"<figure><img src='{_uri(_png(img))}' width='{img.shape[1]}' height='{img.shape[0]}'>"
                     f"<figcaption>{html.escape(name)}</figcaption></figure>")
    if plots:
        parts.append("<h2>Plots</h2>")
        for name, fig in plots:
            parts.append(f"<figure><img src='{_uri(_fig_png(fig))}'><figcaption>{html.escape(name)}</figcaption>"
                         f"</figure>")
            plt.close(fig)
    parts.append("<h2>Numbers</h2><pre>" + html.escape(json.dumps(numbers, indent=1, default=str)) + "</pre>")
    parts.append("<h2>Capture</h2><table>" + "".join(
        f"<tr><td>{html.escape(k)}</td><td>{html.escape(json.dumps(v, default=str))}</td></tr>"
        for k, v in meta.items()) + "</table>")
    parts.append(f"<h2>Sheet</h2><img src='{_uri(sheet_png)}' style='max-width:100%'>")
    (out / "report.html").write_text("\n".join(parts))
    return {"html": str(out / "report.html"), "png": str(out / "report.png"), **numbers}
