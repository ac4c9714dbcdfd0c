"""Names that become parts of file paths: session ids and camera names, and the one way to join them.

A session id names a folder of maps (``<output_dir>/<session>/<camera>/``),
a recording's metadata entry and a capture folder, so it is a plain file
name: 1 to 128 characters of letters, digits, ``.``, ``_`` and ``-``,
starting with a letter or digit (no ``/``, no ``..``, no spaces). The wire
format rejects any other session id in a message header. Camera names are
node names, possibly namespaced (``rig1/cam0``); as a path each ``/``
becomes ``_``.

:func:`inside` joins path parts under a root and refuses any result that
is not inside it, whatever the parts hold.
"""

from __future__ import annotations

import re
from pathlib import Path

SESSION_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")
_COMPONENT = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._-]{0,127}")


class UnsafeName(ValueError):
    """A name that cannot be used (it says which and why)."""


def session_id_problem(session: str) -> str | None:
    """Why ``session`` is not a usable session id (None if it is)."""
    if not isinstance(session, str):
        return f"a session id is a string, got {type(session).__name__}"
    if SESSION_ID.fullmatch(session) is None or ".." in session:
        shown = session if len(session) <= 60 else session[:57] + "..."
        return (f"session id {shown!r} is not allowed: use 1-128 letters, digits, '.', '_' or '-', starting with a "
                f"letter or digit (it names a folder)")
    return None


def check_session_id(session: str) -> str:
    problem = session_id_problem(session)
    if problem:
        raise UnsafeName(problem)
    return session


def path_component(name: str, what: str = "name") -> str:
    """``name`` as one safe path component (``/`` -> ``_``); UnsafeName if it cannot be one."""
    if not isinstance(name, str):
        raise UnsafeName(f"{what} must be a string, got {type(name).__name__}")
    flat = name.replace("/", "_")
    if _COMPONENT.fullmatch(flat) is None or ".." in flat:
        shown = name if len(name) <= 60 else name[:57] + "..."
        raise UnsafeName(f"{what} {shown!r} cannot name a folder: use letters, digits, '.', '_', '-' (and '/' "
                         f"between namespaces)")
    return flat


def inside(root: str | Path, *parts: str) -> Path:
    """``root / parts...``, refusing any result outside ``root`` (after resolving symlinks and ``..``)."""
    base = Path(root).resolve()
    out = base.joinpath(*parts).resolve()
    if out != base and base not in out.parents:
        raise UnsafeName(f"{'/'.join(parts)!r} would lead outside {base}")
    return out
