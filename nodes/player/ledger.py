"""What a replay owes the graph at the end of a recording: the SessionEnds the recording never got (pure).

A recording cut short (a recorder stopped or killed mid-session) holds a
session's SessionStart and some of its frames but no SessionEnd; downstream
nodes would wait for that end. The player notes, from the headers it
republishes, each session's start, its frames and its end; at the end of the
recording it publishes, for each session without an end, a SessionEnd
``aborted`` whose ``steps_done`` counts the steps every camera delivered, so
the separator and roughness nodes finish what the frames allow at once.

Likewise a recorded SessionEnd that claims steps the recording lost (a
damaged chunk) is followed by a corrected one (:meth:`SessionLedger.correction`),
so the nodes do not wait for frames that will never come.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lightstage.messages.types import SessionEnd

CUT_SHORT = "the recording ends before this session did (its recorder stopped or was killed): replayed what it holds"
LOST = "frames of this session were lost to damage in the recording: replayed what it holds"


@dataclass
class _Seen:
    steps: list[tuple[str, str]]  # (polarization, pattern), capture order
    cameras: list[str]
    frames: set = field(default_factory=set)  # (camera, pattern, polarization)


class SessionLedger:
    def __init__(self):
        self.sessions: dict[str, _Seen] = {}
        self.ended: set[str] = set()

    def observe(self, header: dict) -> None:
        """One republished message's header (``messages.wire.decode_header``)."""
        schema, session, body = header["schema"], header["session"], header["body"]
        try:
            if schema == "SessionStart":
                steps = [(pol, pat) for pol in body["polarizations"] for pat in body["patterns"]]
                self.sessions[session] = _Seen(steps, list(body["cameras"]))
            elif schema == "SessionEnd":
                self.ended.add(session)
            elif schema == "Frame" and session in self.sessions:
                self.sessions[session].frames.add((body["camera"], body["pattern"], body["polarization"]))
        except (KeyError, TypeError):
            pass  # a body that does not decode: its consumers count it; nothing to owe for it

    def _end(self, sid: str, reason: str) -> SessionEnd:
        seen = self.sessions[sid]
        done = 0
        for pol, pat in seen.steps:
            if not all((cam, pat, pol) in seen.frames for cam in seen.cameras):
                break
            done += 1
        return SessionEnd(status="aborted", reason=reason, steps_total=len(seen.steps), steps_done=done,
                          frames_expected=len(seen.steps) * len(seen.cameras), frames_received=len(seen.frames),
                          retries=0, session=sid)

    def owed(self) -> list[SessionEnd]:
        """The SessionEnds of the sessions that started and never ended, in start order."""
        return [self._end(sid, CUT_SHORT) for sid in self.sessions if sid not in self.ended]

    def correction(self, header: dict) -> SessionEnd | None:
        """For a just republished SessionEnd that claims more steps than the replay delivered: the true end."""
        if header["schema"] != "SessionEnd" or header["session"] not in self.sessions:
            return None
        end = self._end(header["session"], LOST)
        claimed = header["body"].get("steps_done")
        return end if isinstance(claimed, int) and end.steps_done < claimed else None
