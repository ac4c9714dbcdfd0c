"""Check a launch description against the node specs and wire it.

The result, a :class:`Graph`, knows every topic's schema, publishers and
subscribers, and holds one :class:`~nodes.runtime.wiring.Wiring` per node once
endpoints are assigned.

A graph may be **attached** to one that is already running
(:class:`AttachedGraph`, ``lightstage launch FILE --attach ID``, ``lightstage
bag record``): the running graph's topics are then published topics here
too, by publishers named ``node@graph_id``, and this graph's nodes subscribe
to them like to their own. They join those streams mid-way: what was
published before they connected is not theirs and is not counted as lost.
"""

from __future__ import annotations

import importlib
import os
import pkgutil
import secrets
import shutil
import socket
from dataclasses import dataclass, field
from pathlib import Path

from lightstage import nodes
from lightstage.nodes.runtime.spec import (SMALL_FRAME_BYTES, UNKNOWN_FRAME_BYTES, NodeSpec, ParamError, is_glob, match_topics,
                                resolve_topic)
from lightstage.nodes.runtime.gate import KeyPair
from lightstage.nodes.runtime.wiring import PubWiring, SubWiring, Wiring
from .parse import LaunchDescription, LaunchError, NodeDecl
from .registry import RunDirError, run_base

IPC_PATH_MAX = 107  # sun_path of a unix socket, less its terminating zero


def available_types() -> list[str]:
    """Node types: packages under ``nodes/`` with a ``spec`` module and a ``__main__`` (``runtime`` is none)."""
    base = Path(nodes.__file__).parent
    return sorted(m.name for m in pkgutil.iter_modules([str(base)])
                  if m.ispkg and (base / m.name / "spec.py").exists() and (base / m.name / "__main__.py").exists())


def node_spec(type_name: str) -> NodeSpec | None:
    if type_name not in available_types():
        return None
    return importlib.import_module(f"lightstage.nodes.{type_name}.spec").SPEC


@dataclass
class TopicInfo:
    name: str
    schema: str
    publishers: list[str] = field(default_factory=list)
    subscribers: list[tuple[str, str]] = field(default_factory=list)  # (node, mode)


@dataclass
class GraphNode:
    decl: NodeDecl
    spec: NodeSpec
    params: dict
    pubs: dict[str, str]  # port -> topic
    subs: dict[str, tuple[list[str], str]]  # port -> (topics, mode)
    publications: dict = field(default_factory=dict)  # port -> Pub, parameter-dependent ones included
    wiring: Wiring | None = None

    @property
    def name(self) -> str:
        return self.decl.fqname


@dataclass
class AttachedGraph:
    """A running graph whose topics a new graph subscribes to."""

    graph_id: str
    run_dir: str
    #: topic -> {"schema": str, "publishers": {node: {"reliable": endpoint, "lossy": endpoint}}}
    topics: dict[str, dict]
    query: str = ""  # its launcher's query endpoint (to be admitted through its nodes' gates)
    keys: dict[str, str] = field(default_factory=dict)  # node -> CURVE public key (a tcp graph's)

    def publisher_name(self, node: str) -> str:
        return f"{node}@{self.graph_id}"


@dataclass
class Graph:
    description: LaunchDescription
    nodes: dict[str, GraphNode]
    topics: dict[str, TopicInfo]
    graph_id: str = ""
    run_dir: str = ""
    control: str = ""
    query: str = ""
    attached: AttachedGraph | None = None
    #: CURVE (tcp graphs, and graphs attached to one): the launcher's key pair (its control socket, its
    #: watching of every node's lossy socket) and the one it hands to local tools (``topic echo``)
    launcher_keys: KeyPair | None = None
    tool_keys: KeyPair | None = None

    @property
    def curve(self) -> bool:
        return self.description.transport == "tcp" or bool(self.attached and self.attached.keys)

    def external_publishers(self) -> dict[str, tuple[str, dict]]:
        """``node@graph`` -> (the node's name in its graph, its endpoints), for an attached graph."""
        a = self.attached
        if a is None:
            return {}
        return {a.publisher_name(node): (node, eps) for t in a.topics.values() for node, eps in t["publishers"].items()}


def build(desc: LaunchDescription, attach: AttachedGraph | None = None) -> Graph:
    """Validate ``desc`` (types, params, topics) and resolve its topics. Raises LaunchError.

    ``attach``: a running graph whose topics this one's nodes may subscribe to.
    """
    problems: list[str] = []
    gnodes: dict[str, GraphNode] = {}
    types = available_types()
    for decl in desc.nodes:
        spec = node_spec(decl.type)
        if spec is None:
            problems.append(f"{decl.where(decl.type_line)}: unknown node type {decl.type!r} "
                            f"(known: {', '.join(types)})")
            continue
        declared = spec.all_params()
        params_ok = True
        for pname, value in decl.params.items():
            line = decl.param_lines.get(pname)
            where = "command line" if line == 0 else decl.where(line)
            if pname not in declared:
                problems.append(f"{where}: node {decl.fqname!r} ({decl.type}) has no parameter {pname!r} "
                                f"(expected one of: {', '.join(sorted(declared))})")
                params_ok = False
                continue
            try:
                declared[pname].check(pname, value)
            except ParamError as exc:
                problems.append(f"{where}: node {decl.fqname!r}: {exc}")
                params_ok = False
        for port in decl.delivery:
            if port not in spec.subscribes:
                problems.append(f"{decl.where(decl.remap_lines.get(port))}: node {decl.fqname!r} ({decl.type}) "
                                f"has no subscription port {port!r} (ports: {', '.join(sorted(spec.subscribes))})")
        if not params_ok:
            continue
        params = spec.resolve_params(decl.params)
        try:
            publications = spec.all_publishes(params)
        except (OSError, ValueError) as exc:
            problems.append(f"{decl.where()}: node {decl.fqname!r}: {exc}")
            continue
        for port in decl.remap:
            if port not in publications and port not in spec.subscribes:
                problems.append(f"{decl.where(decl.remap_lines.get(port))}: node {decl.fqname!r} ({decl.type}) "
                                f"has no port {port!r} to remap (ports: "
                                f"{', '.join(sorted([*publications, *spec.subscribes]))})")
        pubs: dict[str, str] = {}
        for port, p in publications.items():
            target = decl.remap.get(port, p.topic)
            if isinstance(target, list):
                problems.append(f"{decl.where(decl.remap_lines.get(port))}: publication port {port!r} "
                                f"takes one topic, not a list")
                continue
            try:
                pubs[port] = resolve_topic(target, decl.namespace, decl.name)
            except ValueError as exc:
                problems.append(f"{decl.where(decl.remap_lines.get(port))}: {exc}")
        subs: dict[str, tuple[list[str], str]] = {}
        for port, s in spec.subscribes.items():
            if port in decl.remap:
                raw = decl.remap[port]
            elif s.topics_param:
                raw = params[s.topics_param]
            else:
                raw = s.topic
            names = raw if isinstance(raw, list) else [raw]
            try:
                subs[port] = ([resolve_topic(n, decl.namespace, decl.name) for n in names],
                              decl.delivery.get(port, s.mode))
            except ValueError as exc:
                problems.append(f"{decl.where(decl.remap_lines.get(port))}: {exc}")
        gnodes[decl.fqname] = GraphNode(decl, spec, params, pubs, subs, publications)

    topics: dict[str, TopicInfo] = {}
    for topic, t in (attach.topics if attach else {}).items():
        topics[topic] = TopicInfo(topic, t["schema"], [attach.publisher_name(n) for n in t["publishers"]])
    for gn in gnodes.values():
        for port, topic in gn.pubs.items():
            schema = gn.publications[port].schema
            if attach and topic in attach.topics:
                problems.append(f"{gn.decl.where()}: node {gn.name!r} publishes {topic!r}, which the attached graph "
                                f"{attach.graph_id} publishes already (remap one of them)")
                continue
            info = topics.setdefault(topic, TopicInfo(topic, schema))
            if info.schema != schema:
                problems.append(f"{gn.decl.where()}: node {gn.name!r} publishes {schema} on {topic!r}, "
                                f"but {info.publishers[0]!r} publishes {info.schema} there")
            info.publishers.append(gn.name)
    published = sorted(topics)
    for gn in gnodes.values():
        for port, (names, mode) in list(gn.subs.items()):
            s = gn.spec.subscribes[port]
            resolved: list[str] = []
            for n in names:
                if is_glob(n):
                    hits = match_topics([n], published)
                    if not hits and not s.optional:
                        line = gn.decl.remap_lines.get(port)
                        problems.append(f"{gn.decl.where(line)}: node {gn.name!r} subscribes to {n!r} (port {port!r}) "
                                        f"but no published topic matches it (published: {', '.join(published)})")
                    resolved.extend(t for t in hits if t not in resolved)
                elif n in topics:
                    resolved.append(n)
                elif not s.optional:
                    line = gn.decl.remap_lines.get(port)
                    problems.append(f"{gn.decl.where(line)}: node {gn.name!r} subscribes to {n!r} (port {port!r}) "
                                    f"but no node publishes it (published: {', '.join(published)})")
            for t in resolved:
                if s.schema is not None and topics[t].schema != s.schema:
                    problems.append(f"{gn.decl.where(gn.decl.remap_lines.get(port))}: node {gn.name!r} port "
                                    f"{port!r} expects {s.schema}, but {t!r} carries {topics[t].schema}")
                topics[t].subscribers.append((gn.name, mode))
            gn.subs[port] = (resolved, mode)
    if problems:
        raise LaunchError(problems)
    return Graph(description=desc, nodes=gnodes, topics=topics, attached=attach)


#: Ports handed out by this process (a probe's socket is closed, so the kernel would not keep two apart).
_handed_out: set[tuple[str, int]] = set()


def _ephemeral_low() -> int:
    """The first port of the kernel's ephemeral range (Linux; 32768, its default, where it cannot be read)."""
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def free_tcp_port(address: str) -> int:
    """A tcp port on ``address`` that nothing holds, for a node to bind a moment later.

    Taken below the kernel's ephemeral range: a port from it (what binding port 0 gives) can become the local
    port of any outgoing connection on the host before the node binds it (seen: a joined host's recorder
    refused with EADDRINUSE, and a node on a joined host cannot be moved, so the graph never got ready). The
    kernel never gives a port below that range to anyone who did not ask for it by number.
    """
    high = _ephemeral_low()
    low = max(1024, high - 22768)
    rng = secrets.SystemRandom()
    for _ in range(1000):
        port = rng.randrange(low, high)
        if (address, port) in _handed_out:
            continue
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind((address, port))
            except OSError:
                continue  # held (or lingering) there
        _handed_out.add((address, port))
        return port
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:  # that range is full: the kernel's choice
        s.bind((address, 0))
        return s.getsockname()[1]


def assign_endpoints(graph: Graph, graph_id: str | None = None, hosts: dict | None = None) -> Graph:
    """Create the private run directory and give every node its endpoints and wiring.

    ``hosts`` (a graph across hosts): host -> the joined :class:`~tools.launch.hosts.HostPeer`, whose
    nodes bind the endpoints it chose; the control channel is then tcp on the first host's address.
    """
    graph.graph_id = graph_id or secrets.token_hex(4)
    run_dir = run_base() / graph.graph_id
    run_dir.mkdir(mode=0o700)
    os.chmod(run_dir, 0o700)
    graph.run_dir = str(run_dir)
    desc = graph.description
    remote = {name: eps for peer in (hosts or {}).values() for name, eps in peer.binds.items()}
    graph.control = (f"tcp://{desc.hosts[desc.primary].address}:{free_tcp_port(desc.hosts[desc.primary].address)}"
                     if desc.hosts else f"ipc://{run_dir}/control")
    graph.query = f"ipc://{run_dir}/query"
    binds = {name: remote.get(name) or new_endpoints(graph, name) for name in graph.nodes}
    longest = max([graph.control, graph.query, *(e for b in binds.values() for e in b.values())], key=len)
    if longest.startswith("ipc://") and len(longest) - len("ipc://") > IPC_PATH_MAX:
        shutil.rmtree(run_dir, ignore_errors=True)
        raise RunDirError(f"the run directory {run_base()} is too deep for ipc sockets ({longest[6:]!r} is longer "
                          f"than {IPC_PATH_MAX} bytes): set LIGHTSTAGE_RUN_DIR to a shorter folder")
    external = graph.external_publishers()
    binds.update({qualified: eps for qualified, (_, eps) in external.items()})
    curve = {name: KeyPair.new() for name in graph.nodes} if graph.curve else {}
    if graph.curve:
        graph.launcher_keys, graph.tool_keys = KeyPair.new(), KeyPair.new()
    public = {**{name: k.public for name, k in curve.items()},
              **{q: graph.attached.keys.get(node, "") for q, (node, _) in external.items()}}
    keys = {name: curve[name].public if curve else secrets.token_hex(16) for name in graph.nodes}
    watchers = {"launcher": graph.launcher_keys.public, "tools": graph.tool_keys.public} if curve else {}
    sizes = topic_frame_bytes(graph)
    for name, gn in graph.nodes.items():
        pubs, admitted = [], {}
        for port, topic in gn.pubs.items():
            info = graph.topics[topic]
            reliable = sorted({sub for sub, mode in info.subscribers if mode == "reliable"})
            pubs.append(PubWiring(port, topic, info.schema, reliable))
            admitted.update({subscriber_user(graph.graph_id, s): keys[s] for s in reliable})
        subs = []
        for port, (topics, mode) in gn.subs.items():
            endpoint_kind = "reliable" if mode == "reliable" else "lossy"
            publishers = {p: binds[p][endpoint_kind] for t in topics for p in graph.topics[t].publishers}
            midstream = sorted({external[p][0] for p in publishers if p in external})
            sources = {}
            for t in topics:
                pubs_t = graph.topics[t].publishers
                if not any(p not in external and graph.nodes[p].spec.republishes for p in pubs_t):
                    sources[t] = sorted(external[p][0] if p in external else p for p in pubs_t)
            # every publisher of a reliable topic confirms the join under its own source name (a player's too)
            confirms = {t: sorted(external[p][0] if p in external else p for p in graph.topics[t].publishers)
                        for t in topics} if mode == "reliable" else {}
            limit = max([sizes.get(t, UNKNOWN_FRAME_BYTES) for t in topics] or [SMALL_FRAME_BYTES])
            subs.append(SubWiring(port, topics, mode, publishers, raw=gn.spec.subscribes[port].raw,
                                  midstream=midstream, sources=sources, confirms=confirms, max_bytes=limit + (1 << 20),
                                  server_keys={p: public[p] for p in publishers} if curve else {}))
        gn.wiring = Wiring(name=name, type=gn.spec.type, namespace=gn.decl.namespace, params=gn.params,
                           bind=binds[name], publications=pubs, subscriptions=subs, control=graph.control,
                           graph_id=graph.graph_id, run_dir=graph.run_dir, user=subscriber_user(graph.graph_id, name),
                           key="" if curve else keys[name], admitted=admitted,
                           curve=curve[name].as_dict() if curve else None, watchers=watchers,
                           control_key=graph.launcher_keys.public if curve else "",
                           clocks=clocks_seen_from(desc.host_of(gn.decl), desc.primary, hosts or {}) if desc.hosts else {},
                           hosts={n: desc.host_of(g.decl) for n, g in graph.nodes.items()} if desc.hosts else {})
    return graph


def clocks_seen_from(host: str, primary: str, peers: dict) -> dict[str, list[int]]:
    """Every host's clock offset (its clock minus ``host``'s, ns) and uncertainty, from the offsets the
    primary measured against its own clock (the primary's is 0 +- 0)."""
    measured = {primary: (0, 0), **{name: (p.offset_ns, p.uncertainty_ns) for name, p in peers.items()}}
    base, base_unc = measured.get(host, (0, 0))
    return {name: [0, 0] if name == host else [offset - base, unc + base_unc]
            for name, (offset, unc) in measured.items()}


def new_endpoints(graph: Graph, name: str, attempt: int = 0) -> dict[str, str]:
    """Endpoints for a node to bind: free tcp ports, or ipc sockets in the run directory (``attempt`` > 0:
    after a bind failure, names no one else chose)."""
    desc = graph.description
    if desc.hosts:  # this host's nodes (the others choose their own)
        address = desc.hosts[desc.host_of(graph.nodes[name].decl)].address
        return {mode: f"tcp://{address}:{free_tcp_port(address)}" for mode in ("reliable", "lossy")}
    if desc.transport == "tcp":
        return {mode: f"tcp://{desc.host}:{free_tcp_port(desc.host)}" for mode in ("reliable", "lossy")}
    stem = name.replace("/", ".") + (f".{attempt}" if attempt else "")
    return {"reliable": f"ipc://{graph.run_dir}/{stem}.r", "lossy": f"ipc://{graph.run_dir}/{stem}.l"}


def subscriber_user(graph_id: str, node: str) -> str:
    """A node's user name at its publishers' gates (``nodes/runtime/gate.py``)."""
    return f"{graph_id}/{node}"


def topic_frame_bytes(graph: Graph) -> dict[str, int]:
    """The largest frame each topic may carry, from its publishers' declarations (``NodeSpec.frame_bytes``).

    A node's outputs may depend on what it receives (the separator's planes are as large as the
    cameras' frames), so the sizes are propagated through the graph until they settle.
    """
    sizes = {t: UNKNOWN_FRAME_BYTES for t in (graph.attached.topics if graph.attached else {})}
    for _ in range(len(graph.nodes) + 1):
        changed = False
        for gn in graph.nodes.values():
            received = max([sizes.get(t, 0) for ts, _ in gn.subs.values() for t in ts] or [0])
            if gn.spec.republishes:
                declared = {port: UNKNOWN_FRAME_BYTES for port in gn.pubs}
            else:
                declared = dict(gn.spec.frame_bytes(gn.params, received)) if gn.spec.frame_bytes else {}
            for port, topic in gn.pubs.items():
                size = min(UNKNOWN_FRAME_BYTES, max(SMALL_FRAME_BYTES, declared.get(port, SMALL_FRAME_BYTES)))
                if sizes.get(topic, 0) < size:
                    sizes[topic] = size
                    changed = True
        if not changed:
            break
    return sizes
