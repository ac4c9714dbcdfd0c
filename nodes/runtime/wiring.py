"""The wiring of one node: what the launcher tells a node process at start.

It is plain JSON (``--wiring FILE``) so that a node can also be started by
hand or by another tool: which endpoints to bind, which topics to publish and
who is expected to subscribe to them reliably, which publishers to connect to
for each subscription, and the launcher's control endpoint.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass
class PubWiring:
    port: str
    topic: str
    schema: str
    #: fully qualified names of subscribers wired at launch in reliable mode;
    #: the first publish on the topic waits until all of them have joined.
    reliable_subscribers: list[str] = field(default_factory=list)


@dataclass
class SubWiring:
    port: str
    topics: list[str]
    mode: str  # "reliable" | "latest"
    #: publisher fq name -> endpoint to connect (its reliable or lossy socket, per mode)
    publishers: dict[str, str] = field(default_factory=dict)
    #: deliver undecoded frames (the recorder keeps every message's bytes verbatim)
    raw: bool = False
    #: publishers (by their ``source`` name) whose streams this subscription joins mid-way
    #: (an attached graph's): sequence numbers before the first one received are not losses
    midstream: list[str] = field(default_factory=list)
    #: topic -> the ``source`` names that may publish on it (a message from anyone else is refused and
    #: counted); a topic absent here takes any source (it has a republisher: the player)
    sources: dict[str, list[str]] = field(default_factory=dict)
    #: largest frame (part) a publisher of these topics may send, in bytes (0: no limit); larger ones are
    #: refused by ZeroMQ before they take memory
    max_bytes: int = 0
    #: tcp graphs: publisher fq name -> its CURVE public key (the server key this port's connects expect)
    server_keys: dict[str, str] = field(default_factory=dict)
    #: reliable ports: topic -> the ``source`` names whose confirmation of this subscriber's join the node
    #: waits for before it says it is ready (a respawned node then hears every message published after
    #: its restart is announced); empty (a node started by hand): no wait
    confirms: dict[str, list[str]] = field(default_factory=dict)


@dataclass
class Wiring:
    name: str  # fully qualified: "<namespace>/<name>" or "<name>"
    type: str
    namespace: str
    params: dict[str, Any]
    bind: dict[str, str]  # {"reliable": endpoint, "lossy": endpoint}
    publications: list[PubWiring] = field(default_factory=list)
    subscriptions: list[SubWiring] = field(default_factory=list)
    control: str | None = None
    graph_id: str = ""
    run_dir: str = ""
    #: secret of this spawn of the node: proves to the launcher that control messages come from it
    token: str = ""
    #: the node's credentials as a reliable subscriber (ipc: ZAP PLAIN user name and key, see gate.py)
    user: str = ""
    key: str = ""
    #: user -> key of the subscribers allowed on this node's reliable socket (None: no gate, a node
    #: started by hand)
    admitted: dict[str, str] | None = None
    #: tcp graphs (CURVE, see gate.py): this node's key pair for this run of the graph, the public keys of
    #: those who may also watch its lossy socket (the launcher, its tools), and the launcher's control key
    curve: dict[str, str] | None = None
    watchers: dict[str, str] = field(default_factory=dict)
    control_key: str = ""
    #: other hosts' clocks as seen from this node's host: host -> [offset_ns, uncertainty_ns] (their clock
    #: minus ours), and which host each publisher of this node's subscriptions runs on
    clocks: dict[str, list[int]] = field(default_factory=dict)
    hosts: dict[str, str] = field(default_factory=dict)

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1, sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> "Wiring":
        d = dict(d)
        d["publications"] = [PubWiring(**p) for p in d.get("publications", [])]
        d["subscriptions"] = [SubWiring(**s) for s in d.get("subscriptions", [])]
        return cls(**d)

    @classmethod
    def from_json(cls, text: str) -> "Wiring":
        return cls.from_dict(json.loads(text))


#: What every join marker starts with: 0xFF, a byte UTF-8 never holds, so a marker never matches a topic; and the
#: highest byte, so ZeroMQ, which hands a publisher a subscriber's subscriptions in byte order when they connect
#: (again, after a publisher restarts), hands it the markers after the topics they stand for.
JOIN_PREFIX = b"\xffjoin\0"


def join_topic(subscriber: str, topic: str) -> bytes:
    """The marker subscription a subscriber adds so a publisher knows who joined (see :data:`JOIN_PREFIX`)."""
    return JOIN_PREFIX + subscriber.encode() + b"\0" + topic.encode()


def join_confirmation(marker: bytes, source: str) -> list[bytes]:
    """What a publisher sends back on seeing a join ``marker``: the marker as topic, so only the subscriber
    that made it receives it (a SUB matches by prefix; the NUL after its name keeps other subscribers'
    markers apart), and the publisher's ``source`` name. Its subscriptions reached the publisher before
    the marker, so from then on it receives what the publisher sends."""
    return [marker, source.encode()]


def parse_confirmation(frames: list[bytes]) -> tuple[str, str, str] | None:
    """``(subscriber, topic, source)`` of a join confirmation, or None for any other message."""
    if len(frames) != 2 or not frames[0].startswith(JOIN_PREFIX):
        return None
    parsed = parse_join(b"\1" + frames[0])
    if parsed is None:
        return None
    try:
        return parsed[1], parsed[2], frames[1].decode()
    except UnicodeDecodeError:
        return None


def parse_join(sub_msg: bytes) -> tuple[bool, str, str] | None:
    """Parse an XPUB subscription message; ``(subscribed, subscriber, topic)`` or None."""
    if len(sub_msg) < 2 or sub_msg[0] not in (0, 1) or not sub_msg[1:].startswith(JOIN_PREFIX):
        return None
    rest = sub_msg[1 + len(JOIN_PREFIX):]
    subscriber, sep, topic = rest.partition(b"\0")
    if not sep:
        return None
    try:
        return sub_msg[0] == 1, subscriber.decode(), topic.decode()
    except UnicodeDecodeError:
        return None
