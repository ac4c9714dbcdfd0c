"""Strict parsing of YAML launch files into a :class:`LaunchDescription`.

Parsing only describes; :mod:`tools.launch.graph` checks the description
against the node specs and wires it, :mod:`tools.launch.supervisor` runs it.
Every error carries the file and line and says what was expected; all errors
of a file are collected before anything starts.

Format (see README "Launch files")::

    args:                      # optional: declared arguments
      scene: {default: orange, type: str, help: "simulator scene"}
    include:                   # optional: other launch files, relative paths
      - {file: common.yaml, args: {scene: chart}}
    transport: ipc             # optional: ipc (default) | tcp
    host: 127.0.0.1            # optional: tcp bind address
    hosts:                     # optional: a graph across hosts (tcp, CURVE); the first runs the launcher
      stage: {address: 10.0.0.1, port: 7750}    # port: where the others' launchers reach it
      compute: {address: 10.0.0.2}
    nodes:
      - name: cam0
        type: camera
        namespace: ""          # optional
        params: {backend: sim, scene: $(arg scene)}
        remap: {frames: cam0/frames}   # port -> topic (or list of topics)
        delivery: {frames: latest}     # port -> reliable | latest (default: the port's)
        respawn: {max_restarts: 3, backoff_s: 0.5}   # or true / false
        required: false
        host: compute          # optional (also per include entry): where it runs (default: the first host)

Substitutions in strings: ``$(arg NAME)``, ``$(env NAME)`` or
``$(env NAME default)``, ``$(dirname)`` (folder of the launch file). A value
that is exactly one ``$(arg NAME)`` takes the argument's type.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from lightstage.messages.document import DocumentError, compose, to_python

ARG_TYPES = {"str": str, "int": int, "float": float, "bool": bool}
SUBST = re.compile(r"\$\((\w+)(?:\s+([^)]*?))?\)")


class LaunchError(Exception):
    """One or more problems in launch files, each ``file:line: message``."""

    def __init__(self, problems: list[str]):
        self.problems = problems
        super().__init__("\n".join(problems))


@dataclass
class Respawn:
    enabled: bool = False
    max_restarts: int = 3
    backoff_s: float = 0.5


@dataclass
class NodeDecl:
    name: str
    type: str
    namespace: str
    params: dict[str, Any]
    remap: dict[str, str | list[str]]
    delivery: dict[str, str]
    respawn: Respawn
    required: bool
    file: str
    line: int
    #: line numbers of individual params / remaps, for errors found later
    param_lines: dict[str, int] = field(default_factory=dict)
    remap_lines: dict[str, int] = field(default_factory=dict)
    type_line: int = 0
    host: str = ""  # the host it runs on ("": the first of the description's hosts, or the only one)

    @property
    def fqname(self) -> str:
        return "/".join(p for p in (self.namespace.strip("/"), self.name) if p)

    def where(self, line: int | None = None) -> str:
        return f"{self.file}:{line or self.line}"


@dataclass
class HostDecl:
    """One host of a graph across hosts: its address (nodes bind there) and its launcher's port."""

    name: str
    address: str
    port: int = 7750
    link_timeout_s: float = 30.0  # a host's launcher unheard this long is gone (its nodes exited)


@dataclass
class LaunchDescription:
    file: str
    args: dict[str, Any]
    nodes: list[NodeDecl]
    transport: str = "ipc"
    host: str = "127.0.0.1"
    files: list[str] = field(default_factory=list)  # every file read, includes too
    overrides: list[str] = field(default_factory=list)  # the command line's name:=value
    hosts: dict[str, HostDecl] = field(default_factory=dict)  # in order: the first runs the launcher

    @property
    def primary(self) -> str:
        return next(iter(self.hosts), "")

    def host_of(self, decl: NodeDecl) -> str:
        return decl.host or self.primary


class _Ctx:
    def __init__(self, file: Path, problems: list[str]):
        self.file = file
        self.problems = problems
        self.refused_args: set[str] = set()  # declared, but their value was refused (and that was reported)

    def err(self, node: yaml.Node | None, msg: str) -> None:
        line = node.start_mark.line + 1 if node is not None else 1
        self.problems.append(f"{self.file}:{line}: {msg}")


def _line(node: yaml.Node) -> int:
    return node.start_mark.line + 1


_to_python = to_python


_KIND = {yaml.MappingNode: "a mapping", yaml.SequenceNode: "a list", yaml.ScalarNode: "a scalar"}


def _mapping(ctx: _Ctx, node: yaml.Node, what: str) -> dict[str, tuple[yaml.Node, yaml.Node]] | None:
    """Keys -> (key node, value node) of a mapping node; reports duplicates and non-str keys."""
    if not isinstance(node, yaml.MappingNode):
        ctx.err(node, f"{what} must be a mapping, got {_KIND.get(type(node), 'something else')}")
        return None
    out: dict[str, tuple[yaml.Node, yaml.Node]] = {}
    for k, v in node.value:
        key = _to_python(k)
        if not isinstance(key, str):
            ctx.err(k, f"{what}: keys must be strings, got {key!r}")
            continue
        if key in out:
            ctx.err(k, f"{what}: duplicate key {key!r} (first at line {_line(out[key][0])})")
            continue
        out[key] = (k, v)
    return out


def _check_keys(ctx: _Ctx, m: dict, allowed: set[str], what: str) -> None:
    for key, (knode, _) in m.items():
        if key not in allowed:
            ctx.err(knode, f"unknown key {key!r} in {what} (expected one of: {', '.join(sorted(allowed))})")


def _scalar(ctx: _Ctx, node: yaml.Node, types: tuple[type, ...], what: str, args: dict, dirname: str):
    value = _substitute(ctx, node, _to_python(node), args, dirname)
    if isinstance(value, bool) and bool not in types:
        ok = False
    else:
        ok = isinstance(value, types) or (float in types and isinstance(value, int) and not isinstance(value, bool))
    if not ok:
        names = "/".join(t.__name__ for t in types)
        ctx.err(node, f"{what} must be {names}, got {type(value).__name__} {value!r}")
        return None
    return float(value) if float in types and int not in types and isinstance(value, int) else value


def _substitute(ctx: _Ctx, node: yaml.Node, value: Any, args: dict, dirname: str) -> Any:
    """Apply $(...) substitutions recursively; a lone $(arg x) keeps the arg's type."""
    if isinstance(value, dict):
        return {k: _substitute(ctx, node, v, args, dirname) for k, v in value.items()}
    if isinstance(value, list):
        return [_substitute(ctx, node, v, args, dirname) for v in value]
    if not isinstance(value, str) or "$(" not in value:
        return value
    whole = SUBST.fullmatch(value.strip())
    if whole and whole.group(1) == "arg":
        return _lookup_arg(ctx, node, (whole.group(2) or "").strip(), args)

    def repl(m: re.Match) -> str:
        kind, rest = m.group(1), (m.group(2) or "").strip()
        if kind == "arg":
            return str(_lookup_arg(ctx, node, rest, args))
        if kind == "env":
            name, _, default = rest.partition(" ")
            if name in os.environ:
                return os.environ[name]
            if default:
                return default
            ctx.err(node, f"environment variable {name!r} is not set and has no default")
            return ""
        if kind == "dirname":
            return dirname
        ctx.err(node, f"unknown substitution $({kind} ...) (expected arg, env or dirname)")
        return m.group(0)

    return SUBST.sub(repl, value)


def _lookup_arg(ctx: _Ctx, node: yaml.Node, name: str, args: dict) -> Any:
    if name in ctx.refused_args:
        return ""  # its refusal is the problem to report, not each of its uses
    if name not in args:
        ctx.err(node, f"$(arg {name}) refers to an undeclared argument (declared: {', '.join(sorted(args)) or 'none'})")
        return ""
    return args[name]


def parse_override(text: str) -> tuple[str, Any]:
    """``name:=value`` -> (name, YAML-typed value), like ros2 launch."""
    name, sep, raw = text.partition(":=")
    if not sep or not name:
        raise LaunchError([f"command line: expected name:=value or node.param:=value, got {text!r}"])
    try:
        node = compose(raw, f"command line ({name})") if raw.strip() else None
    except DocumentError as exc:
        raise LaunchError([f"command line: cannot read value of {name!r}: {exc}"]) from None
    return name, to_python(node) if node is not None else ""


def load(path: str | os.PathLike, overrides: list[str] | None = None) -> LaunchDescription:
    """Parse a launch file (and its includes) with ``name:=value`` overrides.

    ``arg:=value`` sets a declared argument of the top file; ``node.param:=value``
    (node by fully qualified name) overrides a node parameter after includes.
    """
    arg_over: dict[str, Any] = {}
    param_over: list[tuple[str, str, Any, str]] = []
    for item in overrides or []:
        name, value = parse_override(item)
        if "." in name:
            node, _, param = name.rpartition(".")
            param_over.append((node, param, value, item))
        else:
            arg_over[name] = value
    problems: list[str] = []
    files: list[str] = []
    desc = _load_file(Path(path), arg_over, problems, files, stack=[], top=True)
    if desc is not None:
        by_name = {n.fqname: n for n in desc.nodes}
        for node, param, value, item in param_over:
            decl = by_name.get(node)
            if decl is None:
                problems.append(f"command line: {item!r}: no node named {node!r} "
                                f"(nodes: {', '.join(sorted(by_name)) or 'none'})")
                continue
            decl.params[param] = value
            decl.param_lines[param] = 0  # 0: came from the command line
    if problems:
        raise LaunchError(problems)
    desc.overrides = list(overrides or [])
    return desc


def declared_args(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The arguments a launch file declares, in file order: ``name``, ``type``, ``help``, ``default`` (absent:
    the argument is required) and ``choices`` if given; LaunchError if the file or its ``args`` are malformed.
    Nothing else of the file is checked (``launch --show-args`` works without the required values)."""
    path = Path(path).resolve()
    problems: list[str] = []
    ctx = _Ctx(path, problems)
    try:
        root = compose(path.read_text(), str(path))
    except OSError as exc:
        raise LaunchError([f"{path}: cannot read launch file: {exc.strerror}"]) from None
    except DocumentError as exc:
        raise LaunchError([str(exc)]) from None
    top_map = _mapping(ctx, root, "launch file") if root is not None else None
    out = []
    entry = (top_map or {}).get("args")
    for name, (_, spec_node) in ((_mapping(ctx, entry[1], "args") or {}) if entry else {}).items():
        sm = _mapping(ctx, spec_node, f"arg {name!r}") or {}
        arg = {"name": name, "type": _to_python(sm["type"][1]) if "type" in sm else "str",
               "help": _to_python(sm["help"][1]) if "help" in sm else ""}
        for key in ("default", "choices"):
            if key in sm:
                arg[key] = _to_python(sm[key][1])
        out.append(arg)
    if problems:
        raise LaunchError(problems)
    return out


def _load_file(path: Path, arg_values: dict, problems: list[str], files: list[str], stack: list[Path],
               top: bool) -> LaunchDescription | None:
    path = path.resolve()
    ctx = _Ctx(path, problems)
    if path in stack:
        problems.append(f"{stack[-1]}: include cycle: {' -> '.join(map(str, stack + [path]))}")
        return None
    try:
        text = path.read_text()
    except OSError as exc:
        problems.append(f"{path}: cannot read launch file: {exc.strerror}")
        return None
    files.append(str(path))
    try:
        root = compose(text, str(path))  # no aliases, no tags beyond plain YAML, bounded depth
    except DocumentError as exc:
        problems.append(str(exc))
        return None
    if root is None:
        problems.append(f"{path}:1: empty launch file (expected a mapping with 'nodes')")
        return None
    top_map = _mapping(ctx, root, "launch file")
    if top_map is None:
        return None
    _check_keys(ctx, top_map, {"args", "include", "nodes", "transport", "host", "hosts"}, "the launch file")
    dirname = str(path.parent)
    args = _parse_args(ctx, top_map.get("args"), arg_values, top)
    desc = LaunchDescription(file=str(path), args=args, nodes=[], files=files)
    if "transport" in top_map:
        t = _scalar(ctx, top_map["transport"][1], (str,), "transport", args, dirname)
        if t is not None and t not in ("ipc", "tcp"):
            ctx.err(top_map["transport"][1], f"transport must be 'ipc' or 'tcp', got {t!r}")
        elif t:
            desc.transport = t
    if "host" in top_map:
        h = _scalar(ctx, top_map["host"][1], (str,), "host", args, dirname)
        if h:
            desc.host = h
    if "hosts" in top_map:
        if not top:
            ctx.err(top_map["hosts"][0], "hosts belong in the top launch file, not in an included one")
        else:
            desc.hosts = _parse_hosts(ctx, top_map["hosts"][1], args, dirname)
            if desc.hosts:
                if "transport" in top_map and desc.transport != "tcp":
                    ctx.err(top_map["transport"][1], "a graph across hosts runs on tcp (transport: tcp or none)")
                desc.transport = "tcp"
    if "include" in top_map:
        inc = top_map["include"][1]
        if not isinstance(inc, yaml.SequenceNode):
            ctx.err(inc, "include must be a list of {file: ..., args: {...}}")
        else:
            for item in inc.value:
                m = _mapping(ctx, item, "include entry")
                if m is None:
                    continue
                _check_keys(ctx, m, {"file", "args", "host"}, "include entry")
                if "file" not in m:
                    ctx.err(item, "include entry needs 'file'")
                    continue
                fname = _scalar(ctx, m["file"][1], (str,), "include file", args, dirname)
                if fname is None:
                    continue
                inc_args = {}
                if "args" in m:
                    am = _mapping(ctx, m["args"][1], "include args")
                    for k, (_, vnode) in (am or {}).items():
                        inc_args[k] = _substitute(ctx, vnode, _to_python(vnode), args, dirname)
                sub = _load_file(path.parent / fname, inc_args, problems, files, stack + [path], top=False)
                if sub is not None:
                    host = _scalar(ctx, m["host"][1], (str,), "host", args, dirname) if "host" in m else ""
                    for n in sub.nodes:
                        n.host = n.host or host or ""
                    desc.nodes.extend(sub.nodes)
    if "nodes" in top_map:
        nodes = top_map["nodes"][1]
        if not isinstance(nodes, yaml.SequenceNode):
            ctx.err(nodes, "nodes must be a list")
        else:
            for item in nodes.value:
                decl = _parse_node(ctx, item, args, dirname)
                if decl is not None:
                    desc.nodes.append(decl)
    elif "include" not in top_map:
        ctx.err(root, "launch file has neither 'nodes' nor 'include'")
    if top:
        for n in desc.nodes:
            if n.host and n.host not in desc.hosts:
                problems.append(f"{n.where()}: node {n.fqname!r} runs on host {n.host!r}, which the launch file does "
                                f"not declare (hosts: {', '.join(desc.hosts) or 'none'})")
    seen: dict[str, NodeDecl] = {}
    for n in desc.nodes:
        if n.fqname in seen:
            problems.append(f"{n.where()}: duplicate node name {n.fqname!r} (also at {seen[n.fqname].where()})")
        seen[n.fqname] = n
    return desc


def _parse_args(ctx: _Ctx, entry, given: dict, top: bool) -> dict[str, Any]:
    declared: dict[str, Any] = {}
    if entry is None:
        for name in given:
            ctx.problems.append(f"{ctx.file}:1: argument {name!r} given but the launch file declares none")
        return declared
    knode, vnode = entry
    m = _mapping(ctx, vnode, "args")
    if m is None:
        return declared
    for name, (kn, spec_node) in m.items():
        sm = _mapping(ctx, spec_node, f"arg {name!r}")
        if sm is None:
            continue
        _check_keys(ctx, sm, {"default", "type", "help", "choices"}, f"arg {name!r}")
        typ = "str"
        if "type" in sm:
            typ = _to_python(sm["type"][1])
            if typ not in ARG_TYPES:
                ctx.err(sm["type"][1], f"arg {name!r}: type must be one of {', '.join(ARG_TYPES)}, got {typ!r}")
                continue
        want = ARG_TYPES[typ]
        if name in given:
            value, where = given[name], "given value"
        elif "default" in sm:
            value, where = _to_python(sm["default"][1]), "default"
        else:
            ctx.err(kn, f"argument {name!r} is required (no default); pass {name}:=VALUE")
            continue
        if want is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if want is str and isinstance(value, (int, float)) and not isinstance(value, bool) and where == "given value":
            value = str(value)  # scene:=1 means the string "1" for a str argument
        if not isinstance(value, want) or (want is not bool and isinstance(value, bool)):
            ctx.err(kn, f"argument {name!r} expects {typ}, {where} is {type(value).__name__} {value!r}")
            continue
        if "choices" in sm:
            choices = _to_python(sm["choices"][1])
            if isinstance(choices, list) and value not in choices:
                ctx.err(kn, f"argument {name!r} must be one of {choices}, got {value!r}")
                continue
        declared[name] = value
    ctx.refused_args = set(m) - set(declared)  # each one skipped above was reported
    for name in given:
        if name not in m:
            ctx.problems.append(f"{ctx.file}:{_line(vnode)}: unknown argument {name!r} "
                                f"(declared: {', '.join(sorted(m)) or 'none'})")
    return declared


NODE_KEYS = {"name", "type", "namespace", "params", "remap", "delivery", "respawn", "required", "host"}


def _parse_hosts(ctx: _Ctx, node: yaml.Node, args: dict, dirname: str) -> dict[str, HostDecl]:
    hosts: dict[str, HostDecl] = {}
    m = _mapping(ctx, node, "hosts")
    for name, (knode, vnode) in (m or {}).items():
        if not NAME_RE.match(name):
            ctx.err(knode, f"host name {name!r} must be a letter or _ followed by letters, digits or _")
            continue
        hm = _mapping(ctx, vnode, f"host {name!r}")
        if hm is None:
            continue
        _check_keys(ctx, hm, {"address", "port", "link_timeout_s"}, f"host {name!r}")
        if "address" not in hm:
            ctx.err(vnode, f"host {name!r} needs 'address' (the IP address its nodes bind)")
            continue
        h = HostDecl(name, _scalar(ctx, hm["address"][1], (str,), "address", args, dirname) or "")
        if "port" in hm:
            port = _scalar(ctx, hm["port"][1], (int,), "port", args, dirname)
            if port is not None and not 0 < port < 65536:
                ctx.err(hm["port"][1], f"port must be 1-65535, got {port}")
            elif port is not None:
                h.port = port
        if "link_timeout_s" in hm:
            t = _scalar(ctx, hm["link_timeout_s"][1], (float,), "link_timeout_s", args, dirname)
            if t is not None and t > 0:
                h.link_timeout_s = float(t)
        hosts[name] = h
    return hosts
NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def _parse_node(ctx: _Ctx, item: yaml.Node, args: dict, dirname: str) -> NodeDecl | None:
    m = _mapping(ctx, item, "node entry")
    if m is None:
        return None
    _check_keys(ctx, m, NODE_KEYS, "node entry")
    ok = True
    for key in ("name", "type"):
        if key not in m:
            ctx.err(item, f"node entry needs {key!r}")
            ok = False
    if not ok:
        return None
    name = _scalar(ctx, m["name"][1], (str,), "node name", args, dirname)
    ntype = _scalar(ctx, m["type"][1], (str,), "node type", args, dirname)
    if name is None or ntype is None:
        return None
    if not NAME_RE.match(name):
        ctx.err(m["name"][1], f"node name {name!r} must be a letter or _ followed by letters, digits or _")
        return None
    namespace = ""
    if "namespace" in m:
        namespace = _scalar(ctx, m["namespace"][1], (str,), "namespace", args, dirname) or ""
        if namespace and not all(NAME_RE.match(p) for p in namespace.strip("/").split("/")):
            ctx.err(m["namespace"][1], f"namespace {namespace!r} must be names separated by '/'")
    params: dict[str, Any] = {}
    param_lines: dict[str, int] = {}
    if "params" in m:
        pm = _mapping(ctx, m["params"][1], f"params of node {name!r}")
        for pname, (pk, pv) in (pm or {}).items():
            params[pname] = _substitute(ctx, pv, _to_python(pv), args, dirname)
            param_lines[pname] = _line(pv)
    remap: dict[str, str | list[str]] = {}
    remap_lines: dict[str, int] = {}
    if "remap" in m:
        rm = _mapping(ctx, m["remap"][1], f"remap of node {name!r}")
        for port, (rk, rv) in (rm or {}).items():
            value = _substitute(ctx, rv, _to_python(rv), args, dirname)
            if isinstance(value, str) or (isinstance(value, list) and value and all(isinstance(v, str) for v in value)):
                remap[port] = value
                remap_lines[port] = _line(rv)
            else:
                ctx.err(rv, f"remap {port!r} must be a topic name or a non-empty list of topic names")
    delivery: dict[str, str] = {}
    if "delivery" in m:
        dm = _mapping(ctx, m["delivery"][1], f"delivery of node {name!r}")
        for port, (dk, dv) in (dm or {}).items():
            mode = _scalar(ctx, dv, (str,), f"delivery of port {port!r}", args, dirname)
            if mode is not None and mode not in ("reliable", "latest"):
                ctx.err(dv, f"delivery of port {port!r} must be 'reliable' or 'latest', got {mode!r}")
            elif mode is not None:
                delivery[port] = mode
                remap_lines.setdefault(port, _line(dv))
    respawn = Respawn()
    if "respawn" in m:
        rv = m["respawn"][1]
        if isinstance(rv, yaml.MappingNode):
            rmap = _mapping(ctx, rv, "respawn")
            _check_keys(ctx, rmap, {"max_restarts", "backoff_s"}, "respawn")
            respawn.enabled = True
            if "max_restarts" in rmap:
                v = _scalar(ctx, rmap["max_restarts"][1], (int,), "respawn.max_restarts", args, dirname)
                if v is not None:
                    respawn.max_restarts = v
            if "backoff_s" in rmap:
                v = _scalar(ctx, rmap["backoff_s"][1], (float,), "respawn.backoff_s", args, dirname)
                if v is not None:
                    respawn.backoff_s = v
        else:
            v = _scalar(ctx, rv, (bool,), "respawn", args, dirname)
            respawn.enabled = bool(v)
    required = False
    if "required" in m:
        required = bool(_scalar(ctx, m["required"][1], (bool,), "required", args, dirname))
    host = _scalar(ctx, m["host"][1], (str,), "host", args, dirname) if "host" in m else ""
    return NodeDecl(name=name, type=ntype, namespace=namespace.strip("/"), params=params, remap=remap,
                    delivery=delivery, respawn=respawn, required=required, file=str(ctx.file), line=_line(item),
                    param_lines=param_lines, remap_lines=remap_lines, type_line=_line(m["type"][1]), host=host or "")
