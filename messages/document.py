"""Strict YAML (and JSON) documents: what capture manifests, rig files and launch files are read with.

:func:`compose` parses a text into YAML nodes (with line numbers) and refuses
what an operator's file has no business holding and a hostile one uses:

* aliases and anchors (``&a`` / ``*a``: an alias bomb expands a few lines
  into gigabytes),
* tags beyond the plain ones (``!!python/object`` and friends),
* nesting deeper than ``max_depth`` or more than ``max_nodes`` nodes,
* duplicate keys (YAML would keep the last silently).

:class:`Doc` then reads a mapping field by field, with types, ranges and
finiteness checked; :meth:`Doc.finish` refuses every key that was not read
(a typo such as ``calibraton:``), suggesting the closest known one. Every
error is a :class:`DocumentError` ``"<file>:<line>: <field>: <problem>"``.
"""

from __future__ import annotations

import difflib
import math
from typing import Any

import yaml

#: libyaml's parser where PyYAML was built with it (its wheels are): the pure-Python one reads ~0.7 MB/s, so a
#: hostile 10 MB value took 15 s to refuse
PARSER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
PLAIN_TAGS = {f"tag:yaml.org,2002:{t}" for t in ("str", "int", "float", "bool", "null", "seq", "map")}
_KIND = {yaml.MappingNode: "a mapping", yaml.SequenceNode: "a list", yaml.ScalarNode: "a value"}


class DocumentError(ValueError):
    """A document that cannot be used; the text names the file, line and field."""


def compose(text: str, where: str, *, max_depth: int = 32, max_nodes: int = 200_000) -> yaml.Node | None:
    """Parse ``text`` into YAML nodes after refusing aliases, odd tags, deep or huge documents.

    Aliases, depth and size are refused from the parser's events, as they stream, before any node is made: a
    10 MB list of 5 million values took 45 s and 1.9 GB to refuse once it was composed.
    """
    try:
        depth = count = 0
        for event in yaml.parse(text, Loader=PARSER):
            anchor = getattr(event, "anchor", None)
            if isinstance(event, yaml.AliasEvent) or anchor is not None:
                raise DocumentError(f"{where}:{event.start_mark.line + 1}: YAML anchors and aliases are not allowed "
                                    f"(write the values out)")
            if isinstance(event, (yaml.ScalarEvent, yaml.CollectionStartEvent)):
                count += 1
                if depth + 1 > max_depth:  # the top value is at depth 1
                    raise DocumentError(f"{where}:{event.start_mark.line + 1}: nested deeper than {max_depth} levels")
                if count > max_nodes:
                    raise DocumentError(f"{where}: more than {max_nodes} values")
                if isinstance(event, yaml.CollectionStartEvent):
                    depth += 1
            elif isinstance(event, yaml.CollectionEndEvent):
                depth -= 1
        root = yaml.compose(text, Loader=PARSER)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark else 1
        problem = getattr(exc, "problem", None) or exc
        lines = text.split("\n")
        if mark and mark.line < len(lines) and lines[mark.line][mark.column:mark.column + 1] == "\t":
            problem = f"{problem} (a tab: YAML indents with spaces)"  # libyaml does not say which character
        raise DocumentError(f"{where}:{line}: not valid YAML: {problem}") from None
    if root is None:
        return None
    stack = [root]
    while stack:
        node = stack.pop()
        if node.tag not in PLAIN_TAGS:
            raise DocumentError(f"{where}:{line_of(node)}: tag {node.tag!r} is not allowed (plain YAML values only)")
        if isinstance(node, yaml.MappingNode):
            stack.extend(n for pair in node.value for n in pair)
        elif isinstance(node, yaml.SequenceNode):
            stack.extend(node.value)
    return root


def line_of(node: yaml.Node) -> int:
    return node.start_mark.line + 1


def to_python(node: yaml.Node) -> Any:
    """The plain value of a node that :func:`compose` accepted."""
    loader = yaml.SafeLoader("")
    try:
        return loader.construct_object(node, deep=True)
    finally:
        loader.dispose()


def load(text: str, where: str, **limits) -> "Doc":
    """A document whose top level must be a mapping."""
    root = compose(text, where, **limits)
    if root is None:
        raise DocumentError(f"{where}:1: empty document (expected a mapping)")
    return Doc(root, where, "")


def finite(value) -> bool:
    """Whether every number in ``value`` (nested lists and maps too) is finite."""
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, (list, tuple)):
        return all(finite(v) for v in value)
    if isinstance(value, dict):
        return all(finite(v) for v in value.values())
    return True


class Doc:
    """A mapping node read field by field (see the module docstring)."""

    def __init__(self, node: yaml.Node, where: str, path: str):
        self.where, self.path, self.node = where, path, node
        if not isinstance(node, yaml.MappingNode):
            raise self.error(node, f"must be a mapping, got {_KIND.get(type(node), 'something else')}")
        self.items: dict[str, tuple[yaml.Node, yaml.Node]] = {}
        for k, v in node.value:
            key = to_python(k)
            if not isinstance(key, str):
                raise self.error(k, f"keys must be strings, got {key!r}")
            if key in self.items:
                raise self.error(k, f"duplicate key {key!r} (first at line {line_of(self.items[key][0])})")
            self.items[key] = (k, v)
        self.read: set[str] = set()

    def error(self, node: yaml.Node | None, problem: str, key: str | None = None) -> DocumentError:
        field = ".".join(p for p in (self.path, key) if p)
        line = line_of(node) if node is not None else line_of(self.node)
        return DocumentError(f"{self.where}:{line}: {field + ': ' if field else ''}{problem}")

    def __contains__(self, key: str) -> bool:
        return key in self.items

    def keys(self) -> list[str]:
        return list(self.items)

    def line(self, key: str) -> int:
        return line_of(self.items[key][1]) if key in self.items else line_of(self.node)

    def raw(self, key: str) -> yaml.Node:
        self.read.add(key)
        return self.items[key][1]

    def take(self, key: str, types, *, default=..., minimum=None, maximum=None, above=None, choices=None,
             length=None, allow_nonfinite: bool = False):
        """The value of ``key``, checked: ``types`` (a type or tuple; ints pass for float), ranges
        (``minimum``/``maximum`` inclusive, ``above`` exclusive), ``choices``, ``length`` of a list, finiteness."""
        if key not in self.items:
            if default is ...:
                raise self.error(None, f"missing field {key!r}")
            return default
        node = self.raw(key)
        value = to_python(node)
        types = types if isinstance(types, tuple) else (types,)
        if float in types and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        ok = isinstance(value, types) and not (isinstance(value, bool) and bool not in types)
        if value is None and type(None) in types:
            ok = True
        if not ok:
            names = " or ".join("null" if t is type(None) else t.__name__ for t in types)
            raise self.error(node, f"must be {names}, got {type(value).__name__} {_short(value)}", key)
        if not allow_nonfinite and not finite(value):
            raise self.error(node, f"must be finite, got {_short(value)}", key)
        if length is not None and isinstance(value, list) and len(value) not in (
                length if isinstance(length, tuple) else (length,)):
            raise self.error(node, f"needs {' or '.join(map(str, length if isinstance(length, tuple) else (length,)))}"
                                   f" values, got {len(value)}", key)
        for v in value if isinstance(value, list) else [value]:
            if isinstance(value, list) and (isinstance(v, bool) or not isinstance(v, (int, float))) and (
                    minimum is not None or maximum is not None or above is not None):
                raise self.error(node, f"must hold numbers, got {_short(v)}", key)
            if minimum is not None and v < minimum:
                raise self.error(node, f"must be >= {minimum}, got {_short(v)}", key)
            if maximum is not None and v > maximum:
                raise self.error(node, f"must be <= {maximum}, got {_short(v)}", key)
            if above is not None and not v > above:
                raise self.error(node, f"must be > {above}, got {_short(v)}", key)
        if choices is not None and value not in choices:
            raise self.error(node, f"must be one of {list(choices)}, got {_short(value)}", key)
        return value

    def sub(self, key: str, *, default_empty: bool = False) -> "Doc | None":
        """A nested mapping (None if absent, or an empty one with ``default_empty``)."""
        if key not in self.items:
            return Doc(yaml.MappingNode("tag:yaml.org,2002:map", [], self.node.start_mark, self.node.end_mark),
                       self.where, self._child(key)) if default_empty else None
        node = self.raw(key)
        if isinstance(node, yaml.ScalarNode) and to_python(node) is None and default_empty:
            raise self.error(node, "must be a mapping, got null (leave the key out instead)", key)
        if not isinstance(node, yaml.MappingNode):
            raise self.error(node, f"must be a mapping, got {_KIND.get(type(node), 'something else')}", key)
        return Doc(node, self.where, self._child(key))

    def items_list(self, key: str) -> list[tuple[int, yaml.Node]]:
        """(index, node) of a list field."""
        node = self.raw(key)
        if not isinstance(node, yaml.SequenceNode):
            raise self.error(node, f"must be a list, got {_KIND.get(type(node), 'something else')}", key)
        return list(enumerate(node.value))

    def doc_at(self, key: str, index: int, node: yaml.Node) -> "Doc":
        return Doc(node, self.where, f"{self._child(key)}[{index}]")

    def _child(self, key: str) -> str:
        return ".".join(p for p in (self.path, key) if p)

    def finish(self, also_allowed: tuple[str, ...] = ()) -> None:
        """Refuse keys that were never read (typos), naming the closest known one."""
        known = self.read | set(also_allowed)
        for key, (knode, _) in self.items.items():
            if key not in known:
                close = difflib.get_close_matches(key, sorted(known | set(self._expected)), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise self.error(knode, f"unknown key {key!r}{hint}")

    _expected: tuple[str, ...] = ()

    def expect(self, *keys: str) -> "Doc":
        """Declare every key this mapping may hold (for the suggestions of :meth:`finish`)."""
        self._expected = keys
        return self


def _short(value) -> str:
    s = repr(value)
    return s if len(s) <= 60 else s[:57] + "..."
