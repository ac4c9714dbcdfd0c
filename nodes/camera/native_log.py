"""What native camera libraries print on the process's stdout and stderr, as structured log records.

depthai (spdlog) and pylon write straight to file descriptors 1 and 2, past the node's logger: a device
search without a device prints ``[2026-12-15 14:27:39.162] [depthai] [warning] USB protocol not available
...`` (on stdout), interleaved with the node's records and in no log shipper's format.
:func:`native_output` points fds 1 and 2 at a temporary file around such a call and hands each line to
``sink(level, source, text)`` afterwards. Only calls made from the node's main thread while nothing else
logs are wrapped (opening the camera): the descriptors are the whole process's.
"""

from __future__ import annotations

import os
import re
import sys
import tempfile
from contextlib import contextmanager
from typing import Callable, Iterator

#: spdlog's default line: ``[time] [logger] [level] text``
_SPDLOG = re.compile(r"^\[(?P<time>[^\]]*)\]\s*\[(?P<source>[^\]]*)\]\s*\[(?P<level>[a-z]+)\]\s*(?P<text>.*)$")
_LEVELS = {"trace": "debug", "debug": "debug", "info": "info", "warning": "warning", "warn": "warning",
           "error": "error", "err": "error", "critical": "error"}


def parse_native_line(line: str, default_source: str) -> tuple[str, str, str]:
    """``(level, source, text)`` of one line a native library printed; unknown formats are warnings."""
    m = _SPDLOG.match(line.strip())
    if m:
        return _LEVELS.get(m["level"], "warning"), m["source"] or default_source, m["text"]
    return "warning", default_source, line.strip()


@contextmanager
def native_output(sink: Callable[[str, str, str], None], source: str) -> Iterator[None]:
    """Capture fds 1 and 2 for the duration of the block; then ``sink(level, source, text)`` for every line."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    with tempfile.TemporaryFile() as tmp:
        for fd in saved:
            os.dup2(tmp.fileno(), fd)
        try:
            yield
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            for fd, copy in saved.items():
                os.dup2(copy, fd)
                os.close(copy)
            tmp.seek(0)
            for line in tmp.read().decode("utf-8", "replace").splitlines():
                if line.strip():
                    sink(*parse_native_line(line, source))
