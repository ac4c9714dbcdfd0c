"""The adversarial cases: each test registers what it tries and the outcome it asserts.

``python -m tests.adversarial.table`` writes ``tests/adversarial/README.md``
from this registry; a test keeps that file current. An outcome is what the
test checks, not what it hopes: the table is as true as the suite is green.
"""

from __future__ import annotations

from dataclasses import dataclass

AREAS = ("paths", "recordings", "graph", "configuration", "recorder", "lost work", "fuzzing")


@dataclass(frozen=True)
class Case:
    id: str
    area: str
    input: str
    outcome: str


CASES: dict[str, Case] = {}


def case(area: str, input: str, outcome: str):
    """Decorate a test: it tries ``input`` and asserts ``outcome``."""
    def deco(fn):
        add(fn.__name__.removeprefix("test_"), area, input, outcome)
        return fn
    return deco


def add(id: str, area: str, input: str, outcome: str) -> Case:
    if area not in AREAS:
        raise ValueError(f"unknown area {area!r}")
    if id in CASES:
        raise ValueError(f"case {id!r} registered twice")
    CASES[id] = c = Case(id, area, input, outcome)
    return c
