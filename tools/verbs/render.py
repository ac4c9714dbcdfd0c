"""`lightstage render MAPS`: Torrance-Sparrow renderings of estimated maps, against a photograph."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .common import fail


def register(sub) -> None:
    p = sub.add_parser("render", help="render maps under one LED, a light direction or a pattern",
                       description="Render a maps folder (or, with --truth, the simulator's ground truth of a "
                                   "simulated capture) with Torrance-Sparrow and the tabulated Beckmann m; with "
                                   "--photo, also the absolute difference and PSNR / relative RMSE inside the "
                                   "valid mask.")
    p.add_argument("maps", help="maps folder (holds maps.json)")
    light = p.add_mutually_exclusive_group(required=True)
    light.add_argument("--led", type=int, help="one LED of the capture's layout")
    light.add_argument("--direction", help="a point light direction x,y,z (world frame)")
    light.add_argument("--pattern", help="a pattern id (full, x, q0, ...)")
    p.add_argument("--truth", action="store_true", help="render the simulator's ground-truth maps instead")
    p.add_argument("--photo", help="validation photograph (EXR/PNG/TIFF) to compare with")
    p.add_argument("--photo-dn-per-unit", type=float, default=1.0,
                   help="the photograph's DN per unit radiance (exposure x gain x radiance_scale)")
    p.add_argument("--photo-black", type=float, default=0.0, help="the photograph's black level")
    p.add_argument("--polarization", choices=["none", "cross", "parallel"], default="none")
    p.add_argument("--out", help="output folder (default: the maps folder)")
    p.set_defaults(func=run)


def run(args) -> int:
    from lightstage.messages.layouts import Layout
    from lightstage.nodes.roughness.mapfiles import preview, read_maps, write_exr, write_png
    from lightstage.tools.capture_folder import read_image
    from lightstage.tools.rendering import compare, light_emission, render_scene, scene_from_maps, simulated_truth, truth_maps

    folder = Path(args.maps)
    try:
        maps, side = read_maps(folder)
    except (OSError, KeyError, ValueError) as exc:
        return fail(f"{folder}: not a maps folder ({exc})")
    K = np.asarray(side["intrinsics"]).reshape(3, 3)
    pose = np.asarray(side["pose"]).reshape(4, 4)
    layout = Layout.from_dict(side["layout"])
    if args.truth:
        scene = simulated_truth(side)
        if scene is None:
            return fail("--truth needs a simulated capture (the sidecar names no simulator scene)")
        maps = truth_maps(scene)
    direction = [float(x) for x in args.direction.split(",")] if args.direction else None
    try:
        lay, emission, label = light_emission(layout, led=args.led, direction=direction, pattern=args.pattern,
                                              bit_depth=side.get("bit_depth", 16))
    except ValueError as exc:
        return fail(str(exc))
    scene = scene_from_maps(maps, K, pose)
    img = render_scene(scene, lay, emission, polarization=args.polarization)
    out = Path(args.out) if args.out else folder
    out.mkdir(parents=True, exist_ok=True)
    stem = f"render_{'truth_' if args.truth else ''}{label}"
    write_exr(out / f"{stem}.exr", img)
    write_png(out / f"{stem}.png", preview("diffuse_albedo", img))
    result = {"rendering": str(out / f"{stem}.exr"), "light": label, "pixels": int(scene.mask.sum())}
    if args.photo:
        try:
            photo = read_image(Path(args.photo)).astype(np.float32)
        except ValueError as exc:  # ManifestError: the file named, and why
            return fail(f"--photo: {exc}", 2)
        photo = (photo - args.photo_black) / args.photo_dn_per_unit
        if photo.ndim == 2:
            photo = np.repeat(photo[..., None], 3, -1)
        if photo.shape != img.shape:
            return fail(f"photograph is {photo.shape}, the rendering {img.shape}")
        diff = np.abs(img - photo)
        write_exr(out / f"{stem}_absdiff.exr", diff)
        write_png(out / f"{stem}_absdiff.png", preview("diffuse_albedo", diff))
        result.update(compare(img, photo, scene.mask), difference=str(out / f"{stem}_absdiff.exr"))
        (out / f"{stem}_metrics.json").write_text(json.dumps(result, indent=1))
    print(json.dumps(result))
    return 0
