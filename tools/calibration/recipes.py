"""The sessions each calibration captures, and running them on a graph.

A recipe is a list of sessions, each a pattern set, the polarizations and
(for the simulator, which renders the target; a real rig ignores it) the
scene. The light controller runs them like any capture (``capture`` command
arguments ``pattern_set``, ``polarizations``, ``scene``); the graph's
recorder holds the photographs, and ``split`` hands over a finished file to
read them from while the graph goes on.

======== ================================== ============== =====================
recipe   pattern set                        polarizations  target
======== ================================== ============== =====================
cameras  ``full``, once per board view      parallel       ChArUco board, moved
fixture  ``full+olat`` (full, each LED)     cross+parallel chrome + white balls
check    the rig's own pattern set          cross+parallel chrome + white balls
======== ================================== ============== =====================

``lights``, ``gains`` and ``leaks`` all solve from the one ``fixture``
session (parallel OLAT: chrome highlights; cross OLAT: the white ball's
diffuse; ``full`` in both: the leaks).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from lightstage.messages.targets import Board


@dataclass
class Session:
    pattern_set: str
    polarizations: list[str]
    scene: dict = field(default_factory=dict)
    prompt: str = ""  # what the operator does before it (a real rig: move the board)

    def args(self) -> dict:
        return {"pattern_set": self.pattern_set, "polarizations": list(self.polarizations), "scene": dict(self.scene)}


def camera_views(count: int, board: Board, eyes: list, *, seed: int = 0) -> list[Session]:
    """Board views for the cameras calibration: the origin view (the board at the subject position, facing the
    front camera: it fixes the world frame) first, then views tilted and moved about the board facing each
    camera in turn (a camera that sees the board only obliquely learns little of its principal point)."""
    from lightstage.nodes.camera.sim.targets import board_views, facing

    poses = [board.world_from_board()]
    per = max(1, (count - 1) // max(len(eyes), 1))
    for j, eye in enumerate(eyes):
        poses += board_views(board, per + 1, seed=seed + j, world_from_origin=facing(board, eye))[1:]
    return [Session("full", ["parallel"], {"name": "charuco", "pose": T.ravel().tolist()},
                    "place the board at the subject position, facing the front camera" if i == 0 else
                    f"view {i + 1}/{len(poses)}: tilt and move the board, facing camera "
                    f"{1 + (i - 1) // per if eyes else 1} (keep it in view)")
            for i, T in enumerate(poses)]


def fixture_session() -> Session:
    return Session("full+olat", ["cross", "parallel"], {"name": "fixture"},
                   "place the fixture (chrome and white balls on the board) at the subject position")


def check_session(pattern_set: str) -> Session:
    return Session(pattern_set, ["cross", "parallel"], {"name": "fixture"},
                   "place the fixture at the subject position")


def run_sessions(client, sessions: list[Session], *, recorder: str | None = None, interactive: bool = False,
                 timeout_s: float = 900.0, maps: bool = False, say=None) -> tuple[Path, list[dict]]:
    """Capture ``sessions`` on a running graph; returns the finished recording file holding them and each
    session's capture result. The graph must have a recorder (its file is split after the last session)."""
    from lightstage.tools.client import GraphError
    from lightstage.tools.verbs.capture import capture, find_node

    say = say or (lambda text: print(text, file=sys.stderr, flush=True))
    rec = find_node(client, "recorder", recorder)
    results = []
    for i, s in enumerate(sessions):
        if interactive and s.prompt:
            input(f"{s.prompt}; then press Enter ")
        say(f"session {i + 1}/{len(sessions)}: {s.pattern_set}, {'+'.join(s.polarizations)}")
        out = capture(client, setup=s.args(), maps=maps, timeout_s=timeout_s)
        if out.get("status") != "complete":
            raise GraphError(f"session {out['session']} did not complete: {out.get('reason')}")
        results.append(out)
    expected = {r["session"]: r["frames_received"] for r in results}
    deadline = time.monotonic() + 60.0
    last = None
    while True:  # every frame (and start and end) of every session in the recorder before the file is closed
        held = client.command(rec, "status")["sessions"]
        if all(held.get(sid, 0) >= n + 2 for sid, n in expected.items()) and held == last:
            break
        if time.monotonic() > deadline:
            raise GraphError(f"recorder {rec} holds {held} messages of sessions of {expected} frames")
        last = held
        time.sleep(0.3)
    closed = client.command(rec, "split", timeout_s=60.0)["closed"]
    return Path(closed), results
