"""`lightstage`: one entry point, ROS 2-style nouns and verbs.

    lightstage launch FILE [arg:=value node.param:=value ...] [--attach GRAPH] [--host NAME]
    lightstage keys init | show | allow NAME KEY | list
    lightstage node list
    lightstage topic list | hz | echo | info TOPIC
    lightstage capture            (start a session on a running graph)
    lightstage bag record | info | play | recover | export
    lightstage process DIR | render | report
    lightstage demo               (what `make demo` runs)
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys

VERBS = ["launch", "node", "topic", "keys", "capture", "bag", "console", "process", "batch", "render", "report",
         "calibrate", "demo"]


def _version() -> str:
    try:
        from importlib.metadata import version
        return version("lightstage")
    except Exception:  # noqa: BLE001  (running from a source tree that was never installed)
        return "source"


class Parser(argparse.ArgumentParser):
    """argparse, but a value that begins with a negative number is a value (``--eye -0.34,0.12,0.93``): plain
    argparse knows only lone numbers (``-0.34``) and took a list for an unknown option ("expected one
    argument"). No option of ours begins with a digit. Sub-commands' parsers are of this class too."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-\.?\d")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="lightstage", description=__doc__.split("\n\n")[0],
                    formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"lightstage {_version()}")
    sub = parser.add_subparsers(dest="noun", metavar="COMMAND")
    for name in VERBS:
        try:
            mod = importlib.import_module(f"lightstage.tools.verbs.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"lightstage.tools.verbs.{name}":
                continue  # not built yet
            raise
        mod.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra and hasattr(args, "overrides") and all(":=" in e for e in extra):
        args.overrides += extra  # overrides after options: `launch FILE --id X arg:=v`
    elif extra:
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    if not getattr(args, "func", None):
        parser.print_help()
        return 0 if args.noun is None else 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
