"""`lightstage calibrate ...`: measure what a real rig is, from photographs of known targets.

    lightstage calibrate response SWEEP_FOLDER [--method debevec|robertson] [-o response.json]

An exposure sweep folder holds 8-bit photographs of one static scene at
several exposures and ``sweep.yaml``::

    format: lightstage-sweep/1
    camera: cam0
    frames:
      - {file: t00.png, exposure_s: 0.001}
      - {file: t01.png, exposure_s: 0.002}
      ...
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from .common import fail

SWEEP_FORMAT = "lightstage-sweep/1"


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="measure the rig: camera response curves (and more, see `calibrate -h`)")
    verbs = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    r = verbs.add_parser("response", help="a camera response curve from an exposure sweep (8-bit cameras)",
                         description="Recover a camera's response curve (Debevec & Malik 1997, or Robertson et al. "
                                     "1999, through OpenCV) from 8-bit photographs of a static scene at known "
                                     "exposures. Give the file to the camera node as `response_curve`, or to a "
                                     "capture manifest as camera_model.response_curve.")
    r.add_argument("folder", help="sweep folder: photographs and sweep.yaml")
    r.add_argument("--method", choices=["debevec", "robertson"], default="debevec")
    r.add_argument("-o", "--out", help="where to write the curve (default: FOLDER/response.json)")
    r.set_defaults(func=run_response)


def load_sweep(folder: Path) -> tuple[str, list, list[float]]:
    """(camera, 8-bit images, exposures) of a sweep folder; ValueError naming the problem."""
    from messages.document import DocumentError, load
    from messages.names import UnsafeName, inside
    from tools.capture_folder import ManifestError, read_image

    path = folder / "sweep.yaml"
    try:
        doc = load(path.read_text(), str(path))
        fmt = doc.take("format", str, default=SWEEP_FORMAT)
        if fmt != SWEEP_FORMAT:
            raise ValueError(f"{path}: format {fmt!r} is not {SWEEP_FORMAT!r}")
        camera = doc.take("camera", str, default="cam0")
        images, exposures = [], []
        for i, node in doc.items_list("frames"):
            fd = doc.doc_at("frames", i, node)
            name = fd.take("file", str)
            exposures.append(fd.take("exposure_s", float, above=0.0))
            fd.finish()
            img = read_image(inside(folder, name))
            if img.dtype.name != "uint8":
                raise ValueError(f"{path}: frames[{i}] ({name}) is {img.dtype}: a response curve is measured on "
                                 f"8-bit photographs (16-bit ones are linear already)")
            images.append(img)
        doc.finish()
    except OSError as exc:
        raise ValueError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except (DocumentError, ManifestError, UnsafeName) as exc:
        raise ValueError(str(exc)) from None
    return camera, images, exposures


def run_response(args) -> int:
    from nodes.camera.response import ResponseError, calibrate

    folder = Path(args.folder)
    try:
        camera, images, exposures = load_sweep(folder)
        curve = calibrate(images, exposures, method=args.method, camera=camera)
    except (ValueError, ResponseError) as exc:
        return fail(str(exc), 2)
    out = Path(args.out) if args.out else folder / "response.json"
    curve.save(out)
    print(json.dumps({"response_curve": str(out), "camera": camera, "method": curve.method,
                      "photographs": len(images), "usable": list(curve.usable), "residual": curve.residual}))
    if curve.residual > 0.05:
        print(f"warning: the photographs disagree with one curve by {curve.residual:.1%} (median): was the scene "
              f"static and the exposures right?", file=sys.stderr)
    return 0
