"""Messages that arrive before their session's SessionStart (pure; time is passed in).

A node gets a session's ``SessionStart`` and its data on different topics,
from different publishers, through different sockets: ZeroMQ keeps each
stream in order, not the streams against one another. A node that was busy
(building a lookup table for one session) finds the next session's data
queued beside that session's start and may read the data first.
:class:`EarlyMessages` keeps such messages and gives them back when the
start arrives; what waits longer than ``wait_s`` (a session that really
never started here) is handed back by :meth:`EarlyMessages.expire` with the
reason, for the node to report.
"""

from __future__ import annotations

import numpy as np


def message_bytes(msg) -> int:
    """The bytes of a message's arrays (what holding it costs)."""
    total = 0
    for value in vars(msg).values():
        if isinstance(value, np.ndarray):
            total += value.nbytes
        elif isinstance(value, dict):
            total += sum(v.nbytes for v in value.values() if isinstance(v, np.ndarray))
    return total


class EarlyMessages:
    """Per-session holding area, bounded in time (``wait_s``, counted from the first message held),
    in count (``max_messages``) and in bytes (``max_bytes``) over all sessions: beyond them the oldest
    is evicted."""

    def __init__(self, wait_s: float, max_messages: int = 64, max_bytes: int = 2 << 30):
        self.wait_s = wait_s
        self.max_messages = max_messages
        self.max_bytes = max_bytes
        self.bytes = 0
        self.held: dict[str, list] = {}
        self.due: dict[str, float] = {}

    def hold(self, session: str, msg, now: float) -> list[tuple[object, str]]:
        """Keep ``msg``; returns the (message, reason) pairs evicted to stay within ``max_messages``."""
        if session not in self.held:
            self.held[session] = []
            self.due[session] = now + self.wait_s
        self.held[session].append(msg)
        self.bytes += message_bytes(msg)
        evicted = []
        while len(self) > self.max_messages or (self.bytes > self.max_bytes and len(self) > 0):
            why = (f"more than {self.max_messages} messages" if len(self) > self.max_messages else
                   f"more than {self.max_bytes >> 20} MB") + " wait for their sessions to start"
            oldest = next(iter(self.held))  # no session's list is ever left empty: the first is the oldest
            old = self.held[oldest].pop(0)
            if not self.held[oldest]:
                del self.held[oldest]
                self.due.pop(oldest, None)
            self.bytes -= message_bytes(old)
            evicted.append((old, why))
        return evicted

    def release(self, session: str) -> list:
        """The messages held for ``session``, in arrival order (its SessionStart has arrived)."""
        self.due.pop(session, None)
        out = self.held.pop(session, [])
        self.bytes -= sum(message_bytes(m) for m in out)
        return out

    def expire(self, now: float) -> list[tuple[object, str]]:
        """(message, reason) of every session whose wait is over."""
        out = []
        for session in [s for s, t in self.due.items() if t <= now]:
            del self.due[session]
            for m in self.held.pop(session, []):
                self.bytes -= message_bytes(m)
                out.append((m, f"no SessionStart within {self.wait_s:g} s"))
        return out

    def deadline(self) -> float | None:
        return min(self.due.values(), default=None)

    def __len__(self) -> int:
        return sum(len(v) for v in self.held.values())
