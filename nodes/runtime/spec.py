"""Declarative node specifications: typed parameters and named ports.

A node package exposes ``SPEC`` in ``nodes/<type>/spec.py``. The launcher
imports only these (cheap) modules to check a launch file before anything
starts; the node process validates its parameters with the same code.

Topic names follow ROS: a name starting with ``/`` is absolute, ``~/x`` is
private to the node (``<namespace>/<name>/x``), anything else is relative to
the node's namespace.
"""

from __future__ import annotations

import fnmatch
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

PARAM_TYPES = {"int": int, "float": float, "str": str, "bool": bool, "list": list, "dict": dict}


class ParamError(ValueError):
    """A parameter value that does not fit its declaration (message says which and why)."""


@dataclass(frozen=True)
class Param:
    """A typed node parameter. ``type`` is one of PARAM_TYPES' keys."""

    type: str
    default: Any
    help: str
    choices: tuple | None = None
    minimum: float | None = None
    maximum: float | None = None

    def __post_init__(self):
        if self.type not in PARAM_TYPES:
            raise TypeError(f"unknown param type {self.type!r}")

    def check(self, name: str, value: Any) -> Any:
        """Return ``value`` if it fits (ints are accepted for floats), else raise ParamError."""
        want = PARAM_TYPES[self.type]
        if self.type == "float" and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if (self.type != "bool" and isinstance(value, bool)) or not isinstance(value, want):
            hint = ""
            if self.type == "float" and isinstance(value, str) and _looks_like_a_number(value):
                hint = " (YAML reads 2.0e6 as text: write 2.0e+6 or 2000000.0)"
            raise ParamError(f"parameter {name!r} expects {self.type}, got {type(value).__name__} {value!r}{hint}")
        if not _finite(value):
            raise ParamError(f"parameter {name!r} must hold finite numbers, got {value!r}")
        if self.choices is not None and value not in self.choices:
            raise ParamError(f"parameter {name!r} must be one of {list(self.choices)}, got {value!r}")
        if self.minimum is not None and value < self.minimum:
            raise ParamError(f"parameter {name!r} must be >= {self.minimum}, got {value!r}")
        if self.maximum is not None and value > self.maximum:
            raise ParamError(f"parameter {name!r} must be <= {self.maximum}, got {value!r}")
        return value


@dataclass(frozen=True)
class Pub:
    """A publication port: default topic name and message schema."""

    topic: str
    schema: str
    help: str = ""


@dataclass(frozen=True)
class Sub:
    """A subscription port.

    ``topic`` is the default topic (a list of topics or globs is allowed after
    remapping); ``topics_param`` names a parameter whose value (a list of names
    or globs) gives the topics instead. ``mode`` is ``reliable`` or ``latest``.
    An ``optional`` port may stay unconnected; otherwise a topic nobody
    publishes is a launch error.
    """

    topic: str | list[str]
    schema: str | None  # None: any schema (e.g. the recorder)
    mode: str = "reliable"
    optional: bool = False
    topics_param: str | None = None
    help: str = ""
    raw: bool = False  # deliver the frames undecoded (header checked only): the recorder's port

    def __post_init__(self):
        if self.mode not in ("reliable", "latest"):
            raise TypeError(f"unknown delivery mode {self.mode!r}")


SMALL_FRAME_BYTES = 16 << 20  # logs, stats, light states, a layout of thousands of LEDs
UNKNOWN_FRAME_BYTES = 1 << 30  # a publisher that cannot say (a camera of unset size, a recording)


COMMON_PARAMS: dict[str, Param] = {
    "stats_period_s": Param("float", 1.0, "seconds between Stats messages", minimum=0.05),
    "reliable_hwm": Param("int", 8, "messages queued per reliable subscriber before the publisher waits",
                          minimum=1),
    "latest_hwm": Param("int", 2, "messages queued per latest-mode subscriber before old ones are dropped",
                        minimum=1),
    "join_timeout_s": Param("float", 30.0, "how long a reliable publish waits for wired subscribers to join, "
                            "and the node, before it is ready, for its publishers to confirm its own joins",
                            minimum=0.0),
    "log_level": Param("str", "info", "lowest level logged", choices=("debug", "info", "warning", "error")),
}


@dataclass(frozen=True)
class NodeSpec:
    """What a node type offers: parameters, publications and subscriptions."""

    type: str
    help: str
    params: Mapping[str, Param] = field(default_factory=dict)
    publishes: Mapping[str, Pub] = field(default_factory=dict)
    subscribes: Mapping[str, Sub] = field(default_factory=dict)
    #: publications that depend on the parameters (the player publishes what its recording holds)
    publishes_from_params: Callable[[dict], Mapping[str, Pub]] | None = None
    #: the largest frame (one part of a message, bytes) each publication port may send, from the parameters
    #: and the largest frame the node may receive (0: unknown); ports it leaves out send small messages
    #: (:data:`SMALL_FRAME_BYTES`). The launcher sets each subscriber's limit from these.
    frame_bytes: Callable[[dict, int], Mapping[str, int]] | None = None
    #: the node republishes other nodes' messages verbatim (their ``source`` stays): the player
    republishes: bool = False

    def all_params(self) -> dict[str, Param]:
        return {**COMMON_PARAMS, **self.params}

    def all_publishes(self, params: Mapping[str, Any] | None = None) -> dict[str, Pub]:
        """Ports every node has (log, stats), the declared ones, and those its parameters add."""
        out = {"log": Pub("~/log", "Log", "structured log records"),
               "stats": Pub("~/stats", "Stats", "periodic counters"),
               **self.publishes}
        if self.publishes_from_params is not None and params is not None:
            out.update(self.publishes_from_params(dict(params)))
        return out

    def resolve_params(self, given: Mapping[str, Any]) -> dict[str, Any]:
        """Defaults overlaid with ``given``; unknown names and bad types raise ParamError."""
        declared = self.all_params()
        unknown = sorted(set(given) - set(declared))
        if unknown:
            raise ParamError(f"node type {self.type!r} has no parameter {unknown[0]!r} "
                             f"(parameters: {', '.join(sorted(declared))})")
        out = {}
        for name, p in declared.items():
            out[name] = p.check(name, given[name]) if name in given else p.default
        return out


def _looks_like_a_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def _finite(value) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, (list, tuple)):
        return all(_finite(v) for v in value)
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    return True


def resolve_topic(name: str, namespace: str, node_name: str) -> str:
    """Resolve a topic name as ROS does; the result has no leading slash."""
    if not name:
        raise ValueError("empty topic name")
    if name.startswith("/"):
        out = name[1:]
    elif name.startswith("~/"):
        out = "/".join(p for p in (namespace, node_name, name[2:]) if p)
    else:
        out = "/".join(p for p in (namespace, name) if p)
    out = out.strip("/")
    if not out or "//" in out or any(c.isspace() or c == "\0" for c in out):
        raise ValueError(f"invalid topic name {name!r}")
    return out


def is_glob(name: str) -> bool:
    return any(c in name for c in "*?[")


def match_topics(patterns: list[str], topics: list[str]) -> list[str]:
    """Topics matching any of ``patterns`` (names or fnmatch globs), sorted."""
    return sorted({t for t in topics for p in patterns if fnmatch.fnmatchcase(t, p)})
