"""Where running graphs are found: a private run directory per graph, holding its sockets and ``graph.json``.

``<base>/<graph_id>/graph.json`` says the launcher's pid, the query
endpoint, the launch file and whether the graph is ready. The base is
``$LIGHTSTAGE_RUN_DIR`` (or ``$XDG_RUNTIME_DIR``, or the temp folder) plus
``lightstage-<uid>``, private to the user (0700).
"""

from __future__ import annotations

import json
import os
import shutil
import stat
import tempfile
import time
from pathlib import Path


class RunDirError(RuntimeError):
    """The run directory's base cannot be trusted (another user's, a symlink, not a folder)."""


def run_base() -> Path:
    """Where running graphs keep their sockets and registry: private to this user, or RunDirError.

    A base someone else made (another user could then read or replace the sockets and the wiring files
    with their secrets), a symlink or a file is refused, never adopted.
    """
    root = os.environ.get("LIGHTSTAGE_RUN_DIR") or os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    base = Path(root) / f"lightstage-{os.getuid()}"
    try:
        base.mkdir(mode=0o700)
    except FileExistsError:
        pass
    except OSError as exc:
        raise RunDirError(f"cannot create the run directory {base}: {exc.strerror}") from None
    st = os.lstat(base)
    if stat.S_ISLNK(st.st_mode) or not stat.S_ISDIR(st.st_mode):
        raise RunDirError(f"{base} is a symlink or not a folder: refusing to keep sockets there (remove it, or set "
                          f"LIGHTSTAGE_RUN_DIR)")
    if st.st_uid != os.getuid():
        raise RunDirError(f"{base} belongs to uid {st.st_uid}, not to this user (uid {os.getuid()}): refusing to "
                          f"keep sockets there (remove it, or set LIGHTSTAGE_RUN_DIR)")
    if st.st_mode & 0o077:
        os.chmod(base, 0o700)
    return base


def process_alive(pid: int) -> bool:
    """Whether a process with this pid exists (one of another user's counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return pid > 0
    return True


def write_entry(run_dir: str | Path, info: dict) -> None:
    """Atomically (re)write a graph's ``graph.json``."""
    path = Path(run_dir) / "graph.json"
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(info, indent=1))
    os.replace(tmp, path)


def running_graphs() -> list[dict]:
    """The registry entries of graphs whose launcher is alive, by graph id."""
    out = []
    for reg in sorted(run_base().glob("*/graph.json")):
        try:
            info = json.loads(reg.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(info, dict) and isinstance(info.get("pid"), int) and process_alive(info["pid"]):
            out.append(info)
    return out


def cleanup_stale() -> None:
    """Remove run directories of launchers that are gone (e.g. killed with SIGKILL)."""
    for d in run_base().iterdir():
        reg = d / "graph.json" if not (d / "host.json").exists() else d / "host.json"  # host.json: a joined host's
        try:
            pid = json.loads(reg.read_text())["pid"]
        except (OSError, ValueError, KeyError, TypeError):
            if d.is_dir() and time.time() - d.stat().st_mtime > 60:
                shutil.rmtree(d, ignore_errors=True)
            continue
        if not isinstance(pid, int) or not process_alive(pid):
            shutil.rmtree(d, ignore_errors=True)
