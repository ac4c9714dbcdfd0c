"""A context without sockets, so node logic is tested as plain Python.

``MockContext`` records what the logic publishes and logs; timers run when
the test advances the clock.
"""

from __future__ import annotations

import heapq
import itertools
from typing import Callable

from lightstage.messages.wire import Message, Meta, decode, encode, new_pub_id
from .node import Context, Logger, Timer
from .spec import NodeSpec, resolve_topic


class MockContext(Context):
    def __init__(self, spec: NodeSpec, name: str | None = None, namespace: str = "",
                 remap: dict[str, str] | None = None, roundtrip: bool = True, params: dict | None = None):
        self.spec = spec
        self.params = params  # for publications that depend on parameters (the player)
        self.name = name or spec.type
        self.namespace = namespace
        self._remap = remap or {}
        self.published: list[tuple[str, Message]] = []  # (port, message)
        self.logs: list[dict] = []
        self.log = Logger(self.name, "debug", sink=self._sink, clock=lambda: self._clock)
        self._clock = 0.0
        self._timers: list[tuple[float, int, Timer]] = []
        self._tick = itertools.count()
        self._seq: dict[str, int] = {}
        self._pub_id = new_pub_id()
        self.stopped: str | None = None
        self.health = (True, "")
        self.awake_until = 0.0  # stay_awake
        self.roundtrip = roundtrip  # encode+decode every publish, as the wire would

    def _sink(self, level, event, text, fields):
        self.logs.append({"level": level, "event": event, "text": text, "fields": fields})

    def topic(self, port: str) -> str:
        pubs = self.spec.all_publishes(self.params)
        if port not in pubs:
            raise KeyError(f"{self.name} has no publication port {port!r}")
        return resolve_topic(self._remap.get(port, pubs[port].topic), self.namespace, self.name)

    def clock(self, source: str) -> tuple[int, int]:
        return 0, 0  # one host

    def host_clocks(self) -> dict:
        return {}

    def subscribed_topics(self, port: str) -> list[str]:
        raw = self._remap.get(port, self.spec.subscribes[port].topic)
        return [resolve_topic(t, self.namespace, self.name) for t in (raw if isinstance(raw, list) else [raw])]

    def publish(self, port: str, msg: Message) -> int:
        topic = self.topic(port)
        seq = self._seq.get(topic, 0)
        self._seq[topic] = seq + 1
        if self.roundtrip:
            msg, _ = decode(encode(topic, msg, seq=seq, source=self.name, pub_id=self._pub_id))
        self.published.append((port, msg))
        return seq

    def next_seq(self, port: str) -> int:
        return self._seq.get(self.topic(port), 0)

    def publish_raw(self, port: str, frames: list) -> None:
        self.topic(port)  # the port must exist
        self.published.append((port, [bytes(memoryview(f).cast("B")) for f in frames]))

    def meta(self, msg: Message, topic: str = "test", seq: int = 0, source: str = "test") -> Meta:
        """A Meta for feeding ``on_message`` by hand."""
        return Meta(topic=topic, schema=type(msg).SCHEMA, version=type(msg).VERSION, seq=seq,
                    publish_ns=0, source=source, pub_id=1, nbytes=0)

    def call_later(self, delay_s: float, fn: Callable[[], None]) -> Timer:
        t = Timer(self._clock + delay_s, fn, None)
        heapq.heappush(self._timers, (t.due, next(self._tick), t))
        return t

    def call_every(self, period_s: float, fn: Callable[[], None]) -> Timer:
        t = Timer(self._clock + period_s, fn, period_s)
        heapq.heappush(self._timers, (t.due, next(self._tick), t))
        return t

    def monotonic(self) -> float:
        return self._clock

    def set_health(self, ok: bool, detail: str = "") -> None:
        self.health = (ok, detail)

    def stay_awake(self, until: float) -> None:
        """Recorded (``awake_until``): the mock's loop never sleeps."""
        self.awake_until = until

    def run_in_background(self, job, done) -> None:
        """Runs the job at once (tests see its outcome synchronously)."""
        try:
            result, error = job(), None
        except Exception as exc:  # noqa: BLE001
            result, error = None, exc
        done(result, error)

    def advance(self, seconds: float) -> None:
        """Move the clock forward, running every timer that falls due."""
        end = self._clock + seconds
        while self._timers and self._timers[0][0] <= end:
            due, _, t = heapq.heappop(self._timers)
            self._clock = max(self._clock, due)
            if t.cancelled:
                continue
            if t.period is not None:
                t.due += t.period
                heapq.heappush(self._timers, (t.due, next(self._tick), t))
            t.fn()
        self._clock = end

    def stop(self, reason: str = "", code: int = 0) -> None:
        self.stopped = reason or "stopped"
        self.exit_code = code

    @property
    def stopping(self) -> bool:
        return self.stopped is not None

    def of(self, port: str) -> list[Message]:
        return [m for p, m in self.published if p == port]

    def events(self, level: str | None = None) -> list[str]:
        return [r["event"] for r in self.logs if level is None or r["level"] == level]
