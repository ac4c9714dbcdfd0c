"""Progress of long jobs on a terminal: one bar per stage, fed ``(stage, done, total)``.

The same three numbers are what the pure functions report (``nodes/roughness/pipeline.process``,
``messages.recording`` readers through the verbs) and what nodes log as structured ``*.progress`` events,
so a verb shows a job's progress the same way whether it runs the job itself or watches a node do it.
Bars are drawn with tqdm on stderr, and only when stderr is a terminal (tqdm's ``disable=None``): logs and
pipes get no carriage-return noise.
"""

from __future__ import annotations

import sys
import threading

from tqdm import tqdm


class StageBars:
    """``bars(stage, done, total)``: advance (or open) the bar of ``stage``; a new stage closes the last."""

    def __init__(self, label: str, *, unit: str = "", stream=None, enabled: bool | None = None):
        self.label = label
        self.unit = unit
        self.stream = stream or sys.stderr
        self.enabled = enabled  # None: only on a terminal
        self._bar: tqdm | None = None
        self._stage = ""
        self._lock = threading.Lock()  # stages are reported from worker threads too

    def __call__(self, stage: str, done: int, total: int) -> None:
        with self._lock:
            if stage != self._stage or self._bar is None:
                self._close()
                self._stage = stage
                self._bar = tqdm(total=total, desc=f"{self.label} {stage}".strip(), unit=self.unit or "it",
                                 file=self.stream, disable=None if self.enabled is None else not self.enabled,
                                 leave=False, dynamic_ncols=True)
            if self._bar.total != total:
                self._bar.total = total
            self._bar.n = done
            self._bar.refresh()

    def _close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def close(self) -> None:
        with self._lock:
            self._close()

    def __enter__(self) -> "StageBars":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
