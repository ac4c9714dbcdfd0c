"""`lightstage report SESSION_OR_MAPS`: an HTML page and a PNG sheet to judge a capture at a glance."""

from __future__ import annotations

import json
from pathlib import Path

from .common import fail


def register(sub) -> None:
    p = sub.add_parser("report", help="self-contained HTML report and PNG sheet of a capture",
                       description="Report on a maps folder (holds maps.json) or a session folder (one sub-folder "
                                   "per camera): the maps, and for simulated captures the ground truth, error maps, "
                                   "error histogram, estimated against true m, and the validation rendering.")
    p.add_argument("path", help="maps folder or session folder")
    p.add_argument("--out", help="where to write report.html / report.png (default: next to the maps)")
    p.add_argument("--photo", help="validation photograph for a real capture (linear, radiance units)")
    p.set_defaults(func=run)


def run(args) -> int:
    from lightstage.tools.report import build_report

    path = Path(args.path)
    folders = [path] if (path / "maps.json").exists() else sorted(p.parent for p in path.glob("*/maps.json"))
    if not folders:
        return fail(f"{path}: no maps.json here or in its sub-folders")
    photo = None
    if args.photo:
        from lightstage.tools.capture_folder import read_image
        try:
            photo = read_image(Path(args.photo)).astype("float32")
        except ValueError as exc:  # ManifestError: the file named, and why
            return fail(f"--photo: {exc}", 2)
    results = []
    for f in folders:
        out = Path(args.out) / f.name if args.out and len(folders) > 1 else (Path(args.out) if args.out else f)
        results.append(build_report(f, out, photo))
    print(json.dumps(results if len(results) > 1 else results[0], default=str))
    return 0
