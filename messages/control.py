"""The launcher's two channels: the control channel (launcher <-> nodes) and the query socket (tools -> launcher).

Both carry wire-format messages (:mod:`messages.wire`: ``[topic, msgpack
header]``, no buffers), encoded and decoded by the same code as the data
topics, so they get the same validation and the same :class:`DecodeError`
naming the field. ``messages/CONTROL.md`` specifies them for clients in any
language.

Control channel (topic ``control``), a ZeroMQ ROUTER bound by the launcher,
one DEALER per node:

==================  ==========  ==================================================
message             direction   meaning
==================  ==========  ==================================================
``NodeHello``       node ->     I am up: name, pid, the token of my wiring, endpoints
``NodeReady``       node ->     every subscriber wired to my topics has joined
``NodeHealth``      node ->     whether I can do my job (a camera without its device cannot), why
``GraphReady``      -> node     every node is ready, or gone for good (on_graph_ready runs)
``NodeCommand``     -> node     run a command (``lightstage capture`` ...), id'd
``CommandReply``    node ->     the command's result or error, same id
``NodeShutdown``    -> node     stop now
``NodeBye``         node ->     I am stopping (why)
``BindFailed``      node ->     I cannot bind my endpoint (taken): give me another
``Reconnect``       -> node     publisher P moved: disconnect old endpoints, connect new
``Admit``           -> node     also let these reliable subscribers in (an attached graph)
``PeerRestarted``   -> node     node N was restarted (its state is new)
``PeerGone``        -> node     node N ended for good: do not wait for it
``ClockOffsets``    -> node     the hosts' clocks as seen from the node's host, measured again
==================  ==========  ==================================================

A node proves who it is with the ``token`` the launcher wrote into its
wiring file (a new one per spawn): messages with a wrong token are refused
and counted, so no other process can take over a node's commands.

Query socket (topic ``query``), a ROUTER bound by the launcher; a tool sends
one ``Query`` (``op`` + ``args``) on a REQ socket and gets one
``QueryReply`` (``ok``, ``result`` or ``error``).

Hosts channel (topic ``hosts``), a graph across hosts: the first host's
launcher (the primary) binds a CURVE ROUTER that only the host keys of
``lightstage keys`` pass; each other host's launcher (``lightstage launch FILE
--host NAME``) connects a DEALER and runs that host's nodes for it:

==================  ==========  ==================================================
``HostJoin``        -> primary  I am host H, with this launch description, these endpoints for my nodes
``ClockProbe``      -> host     what time is it (primary's clock at sending)
``ClockEcho``       -> primary  my clock, on receiving probe ``id``
``HostSetup``       -> host     the graph as run (``launch.json``) and the graph id
``SpawnNode``       -> host     start this node with this wiring
``NodeStarted``     -> primary  node N runs as pid P
``NodeExited``      -> primary  node N ended with exit code C (negative: signal)
``SignalNodes``     -> host     send signal S to these nodes' process groups
``HostAlive``       both        heartbeat (a host unheard ``link_timeout_s`` is gone)
``HostBye``         both        the graph (or this host) stops, and why
==================  ==========  ==================================================
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

from .wire import DecodeError, Message, Meta, decode, encode, register

CONTROL_TOPIC = "control"
QUERY_TOPIC = "query"


@register(registry="control")
@dataclass
class NodeHello(Message):
    """A node process is up. ``token`` is the one its wiring file holds; ``endpoints`` what it bound."""

    SCHEMA = "NodeHello"
    VERSION = 1

    name: str
    pid: int
    token: str
    endpoints: dict[str, str]


@register(registry="control")
@dataclass
class NodeReady(Message):
    """Every subscriber wired to the node's topics has joined (its first publishes will not be missed)."""

    SCHEMA = "NodeReady"
    VERSION = 1

    name: str
    token: str


@register(registry="control")
@dataclass
class NodeHealth(Message):
    """Whether the node can do its job (``ok``), and why not (``detail``): a camera node whose device is not
    there runs, is wired and answers commands (ready), but takes no photograph. Sent when it changes."""

    SCHEMA = "NodeHealth"
    VERSION = 1

    name: str
    token: str
    ok: bool
    detail: str


@register(registry="control")
@dataclass
class GraphReady(Message):
    """Every node of the graph is ready."""

    SCHEMA = "GraphReady"
    VERSION = 1


@register(registry="control")
@dataclass
class NodeCommand(Message):
    """Run command ``name`` with ``args``; the node answers with a CommandReply of the same ``id``."""

    SCHEMA = "NodeCommand"
    VERSION = 1

    id: int
    name: str
    args: dict[str, Any] = field(default_factory=dict)


@register(registry="control")
@dataclass
class CommandReply(Message):
    """The answer to NodeCommand ``id``: ``result`` when ``ok``, else ``error`` says why."""

    SCHEMA = "CommandReply"
    VERSION = 1

    name: str
    token: str
    id: int
    ok: bool
    result: Any = None
    error: str = ""


@register(registry="control")
@dataclass
class NodeShutdown(Message):
    """Stop now (the node runs on_stop and exits)."""

    SCHEMA = "NodeShutdown"
    VERSION = 1

    reason: str = ""


@register(registry="control")
@dataclass
class NodeBye(Message):
    """The node is stopping."""

    SCHEMA = "NodeBye"
    VERSION = 1

    name: str
    token: str
    reason: str = ""


@register(registry="control")
@dataclass
class BindFailed(Message):
    """The node could not bind ``endpoint`` (``error`` says why, e.g. the port is taken); it exits and the
    launcher restarts it on a new endpoint, rewiring its subscribers."""

    SCHEMA = "BindFailed"
    VERSION = 1

    name: str
    token: str
    endpoint: str
    error: str


@register(registry="control")
@dataclass
class Reconnect(Message):
    """Publisher ``publisher`` now binds ``endpoints`` (kind -> endpoint) instead of ``old``."""

    SCHEMA = "Reconnect"
    VERSION = 1

    publisher: str
    old: dict[str, str]
    endpoints: dict[str, str]


@register(registry="control")
@dataclass
class Admit(Message):
    """Let these subscribers (ZAP user -> key) through the node's reliable socket too."""

    SCHEMA = "Admit"
    VERSION = 1

    users: dict[str, str]


@register(registry="control")
@dataclass
class PeerRestarted(Message):
    """Node ``node`` was restarted (``how`` it ended); whatever it held of a session is gone."""

    SCHEMA = "PeerRestarted"
    VERSION = 1

    node: str
    how: str
    subscribes: list[str] = field(default_factory=list)


@register(registry="control")
@dataclass
class PeerGone(Message):
    """Node ``node`` ended for good (``how``; it is not required and will not be restarted): nothing waits for it,
    its joins or its confirmations, any more; the graph goes on without it."""

    SCHEMA = "PeerGone"
    VERSION = 1

    node: str
    how: str
    subscribes: list[str] = field(default_factory=list)


@register(registry="control")
@dataclass
class ClockOffsets(Message):
    """A graph across hosts measured the hosts' clocks again: host -> [offset_ns, uncertainty_ns] (that host's
    clock minus the receiving node's host's)."""

    SCHEMA = "ClockOffsets"
    VERSION = 1

    clocks: dict[str, list[int]]


@register(registry="control")
@dataclass
class Query(Message):
    """A tool's request to the launcher: ``op`` (graph, nodes, topics, topic_info, logs, command, shutdown) and
    its ``args``; see ``messages/CONTROL.md``."""

    SCHEMA = "Query"
    VERSION = 1

    op: str
    args: dict[str, Any] = field(default_factory=dict)


@register(registry="control")
@dataclass
class QueryReply(Message):
    """The launcher's answer to one Query."""

    SCHEMA = "QueryReply"
    VERSION = 1

    ok: bool
    result: Any = None
    error: str = ""


@register(registry="control")
@dataclass
class HostJoin(Message):
    """A host's launcher joins the graph: its name, the digest of its launch description (it must be the
    primary's), the endpoints it chose for its nodes (node -> kind -> endpoint)."""

    SCHEMA = "HostJoin"
    VERSION = 1

    host: str
    digest: str
    binds: dict[str, dict[str, str]]
    pid: int


@register(registry="control")
@dataclass
class ClockProbe(Message):
    SCHEMA = "ClockProbe"
    VERSION = 1

    id: int
    sent_ns: int


@register(registry="control")
@dataclass
class ClockEcho(Message):
    SCHEMA = "ClockEcho"
    VERSION = 1

    id: int
    sent_ns: int
    host_ns: int


@register(registry="control")
@dataclass
class HostSetup(Message):
    SCHEMA = "HostSetup"
    VERSION = 1

    graph_id: str
    launch_json: str


@register(registry="control")
@dataclass
class SpawnNode(Message):
    SCHEMA = "SpawnNode"
    VERSION = 1

    name: str
    type: str
    wiring: str  # the Wiring's JSON


@register(registry="control")
@dataclass
class NodeStarted(Message):
    SCHEMA = "NodeStarted"
    VERSION = 1

    name: str
    pid: int


@register(registry="control")
@dataclass
class NodeExited(Message):
    SCHEMA = "NodeExited"
    VERSION = 1

    name: str
    code: int


@register(registry="control")
@dataclass
class SignalNodes(Message):
    SCHEMA = "SignalNodes"
    VERSION = 1

    names: list[str]
    signal: int


@register(registry="control")
@dataclass
class HostAlive(Message):
    SCHEMA = "HostAlive"
    VERSION = 1


@register(registry="control")
@dataclass
class HostBye(Message):
    SCHEMA = "HostBye"
    VERSION = 1

    reason: str = ""


#: What each side may receive.
TO_LAUNCHER = (NodeHello, NodeReady, NodeHealth, CommandReply, NodeBye, BindFailed)
TO_NODE = (GraphReady, NodeCommand, NodeShutdown, Reconnect, Admit, PeerRestarted, PeerGone, ClockOffsets)
TO_PRIMARY = (HostJoin, ClockEcho, NodeStarted, NodeExited, HostAlive, HostBye)
TO_HOST = (HostSetup, ClockProbe, SpawnNode, SignalNodes, HostAlive, HostBye)
HOSTS_TOPIC = "hosts"


def encode_control(msg: Message, *, source: str, pub_id: int, seq: int, topic: str = CONTROL_TOPIC) -> list:
    """Frames of one control (or, with ``topic=QUERY_TOPIC``, query) message."""
    return encode(topic, msg, seq=seq, source=source, pub_id=pub_id)


def decode_control(frames: Sequence, allowed: Sequence[type], topic: str = CONTROL_TOPIC) -> tuple[Message, Meta]:
    """Decode one message of a launcher channel; anything but ``allowed`` types on ``topic`` is a DecodeError."""
    msg, meta = decode(frames, registry="control")
    if meta.topic != topic:
        raise DecodeError("topic", f"expected {topic!r} on this channel, got {meta.topic!r}")
    if not isinstance(msg, tuple(allowed)):
        raise DecodeError("schema", f"{meta.schema} is not accepted here (accepted: "
                                    f"{', '.join(c.SCHEMA for c in allowed)})")
    return msg, meta


def plain(obj):
    """``obj`` as plain msgpack-able values (str keys; anything unknown becomes its str)."""
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [plain(v) for v in obj]
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    return str(obj)
