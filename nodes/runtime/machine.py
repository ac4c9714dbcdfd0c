"""Pure state machines inside nodes, and the driver that wires one to the runtime.

A node's session logic is a *machine*: plain Python with no sockets, no
clock and no devices. It has one entry point,
``handle(event, now) -> list[action]``, and says when it next needs to be
woken, ``deadline() -> float | None`` (on the node's monotonic clock); at
that time the driver hands it a :class:`Tick`. Events and actions are small
frozen dataclasses defined next to the machine. So a machine is tested by
feeding it events and reading its actions, with time as a number.

:class:`Driver` is the shell's half: it feeds events in, logs the
:class:`Log` actions, passes every other action to the node's ``execute``
(which does the I/O: publish, drive a device, compute) and feeds back the
events that ``execute`` returns (a device's answer) before the next action
runs, then sets one timer for the machine's deadline.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Protocol


@dataclass(frozen=True)
class Tick:
    """The machine's deadline has come."""


@dataclass(frozen=True)
class Log:
    """Log a structured record (``event`` a stable dotted code)."""

    level: str
    event: str
    text: str
    fields: dict[str, Any] = field(default_factory=dict)


class Machine(Protocol):
    def handle(self, event, now: float) -> list: ...

    def deadline(self) -> float | None: ...


class Driver:
    """Runs ``machine`` in a node: ``feed(event)``; ``execute(action)`` returns follow-up events (or None)."""

    def __init__(self, ctx, machine: Machine, execute: Callable[[Any], Iterable | None]):
        self.ctx = ctx
        self.machine = machine
        self.execute = execute
        self._timer = None
        self._timer_due: float | None = None

    def feed(self, event) -> None:
        self._run(self.machine.handle(event, self.ctx.monotonic()))
        self._schedule()

    def _run(self, actions: list) -> None:
        for action in actions:
            if isinstance(action, Log):
                self.ctx.log.log(action.level, action.event, action.text, **action.fields)
                continue
            for follow in self.execute(action) or ():
                self._run(self.machine.handle(follow, self.ctx.monotonic()))

    def _schedule(self) -> None:
        due = self.machine.deadline()
        if due == self._timer_due:
            return
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self._timer_due = due
        if due is not None:
            self._timer = self.ctx.call_later(max(0.0, due - self.ctx.monotonic()), self._tick)

    def _tick(self) -> None:
        self._timer = None
        self._timer_due = None
        self.feed(Tick())
