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


class EarlyMessages:
    """Per-session holding area, bounded in time (``wait_s``, counted from the first message held)
    and in count (``max_messages`` over all sessions: beyond it the oldest is evicted)."""

    def __init__(self, wait_s: float, max_messages: int = 64):
        self.wait_s = wait_s
        self.max_messages = max_messages
        self.held: dict[str, list] = {}
        self.due: dict[str, float] = {}

    def hold(self, session: str, msg, now: float) -> list[tuple[object, str]]:
        """Keep ``msg``; returns the (message, reason) pairs evicted to stay within ``max_messages``."""
        if session not in self.held:
            self.held[session] = []
            self.due[session] = now + self.wait_s
        self.held[session].append(msg)
        evicted = []
        while len(self) > self.max_messages:
            oldest = next(s for s in self.held if self.held[s])
            evicted.append((self.held[oldest].pop(0), f"more than {self.max_messages} messages wait for their "
                                                      f"sessions to start"))
        return evicted

    def release(self, session: str) -> list:
        """The messages held for ``session``, in arrival order (its SessionStart has arrived)."""
        self.due.pop(session, None)
        return self.held.pop(session, [])

    def expire(self, now: float) -> list[tuple[object, str]]:
        """(message, reason) of every session whose wait is over."""
        out = []
        for session in [s for s, t in self.due.items() if t <= now]:
            del self.due[session]
            out.extend((m, f"no SessionStart within {self.wait_s:g} s") for m in self.held.pop(session, []))
        return out

    def deadline(self) -> float | None:
        return min(self.due.values(), default=None)

    def __len__(self) -> int:
        return sum(len(v) for v in self.held.values())
