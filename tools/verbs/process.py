"""`lightstage process DIR`: reflectance maps from a folder of photographs and its manifest."""

from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path

from .common import fail


def register(sub) -> None:
    from lightstage.nodes.roughness.mapfiles import EXR_COMPRESSION_HELP, EXR_COMPRESSIONS

    p = sub.add_parser("process", help="maps from a capture folder (photographs + manifest.yaml)",
                       description="Compute the reflectance maps of a capture folder through the roughness node's "
                                   "own code path. The folder format is documented in the README "
                                   "('Offline processing') and in tools/capture_folder.py.")
    p.add_argument("folder")
    p.add_argument("--out", help="output root (default: FOLDER/maps); maps go to OUT/<session>/<camera>/")
    p.add_argument("--workers", type=int, default=0, help="threads that estimate and write the maps (0: one per core)")
    p.add_argument("--textures", action="store_true", help="also write textures/ for DCC tools (base colour, GGX "
                   "roughness, specular, object- and tangent-space normal maps, OpenGL convention)")
    p.add_argument("--exr-compression", choices=tuple(EXR_COMPRESSIONS), default="zip",
                   help=EXR_COMPRESSION_HELP)
    p.set_defaults(func=run)


def run(args) -> int:
    from lightstage.tools.capture_folder import ManifestError, process_folder
    from lightstage.tools.progress import StageBars

    folder = Path(args.folder)
    out = Path(args.out) if args.out else folder / "maps"

    with warnings.catch_warnings(record=True) as caught, StageBars("process") as bars:
        warnings.simplefilter("always")
        try:  # stages: read (photographs), table, estimate (tiles), write (maps)
            result, sidecar, cap = process_folder(folder, out, workers=args.workers or None, progress=bars,
                                                  write_textures=args.textures,
                                                  exr_compression=args.exr_compression)
        except (ManifestError, ValueError) as exc:
            bars.close()
            return fail(str(exc), 2)
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    sat = sum(cap.saturated_pixels.values())
    if sat:
        print(f"warning: {sat} saturated pixel readings in {len(cap.saturated_pixels)} photographs; those pixels "
              f"are masked (flag 'saturated')", file=sys.stderr)
    if not result.complete:
        print(f"warning: missing patterns {', '.join(result.missing)}: omitted {', '.join(result.omitted)}",
              file=sys.stderr)
    print(json.dumps({"folder": sidecar["folder"], "session": cap.session, "camera": cap.camera,
                      "complete": result.complete, "missing_patterns": result.missing,
                      "summary": sidecar["summary"], "saturated_pixels": sidecar["saturated_pixels"],
                      "warnings": [str(w.message) for w in caught]}))
    return 0
