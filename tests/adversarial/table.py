"""Write the table of adversarial cases (``python -m tests.adversarial.table > tests/adversarial/README.md``)."""

from __future__ import annotations

import importlib
import pkgutil
from pathlib import Path

from tests.adversarial.registry import AREAS, CASES

HEADER = """# Adversarial cases

Every hostile or broken input the project has been tried with, and what it
does then. Each row is a test in this folder (`tests/adversarial/`, part of
`make test`) that runs the real processes and files and asserts the outcome
written here; the table is generated from those tests
(`python -m tests.adversarial.table > tests/adversarial/README.md`) and a
test checks it is current. What every row must show: a clear error naming
the input, no traceback, no hang (every command bounded), no write outside
the output folder, no silently wrong result, nothing already captured lost.
"""


def load_all() -> None:
    here = Path(__file__).parent
    for m in pkgutil.iter_modules([str(here)]):
        if m.name.startswith("test_"):
            importlib.import_module(f"tests.adversarial.{m.name}")


def render() -> str:
    load_all()
    lines = [HEADER]
    for area in AREAS:
        rows = [c for c in CASES.values() if c.area == area]
        if not rows:
            continue
        lines += [f"\n## {area.capitalize()} ({len(rows)})\n", "| case | input | outcome (asserted) |", "|---|---|---|"]
        lines += [f"| `{c.id}` | {c.input} | {c.outcome} |" for c in rows]
    lines.append(f"\n{len(CASES)} cases in all.\n")
    return "\n".join(lines)


if __name__ == "__main__":
    print(render(), end="")
