"""Host keys for graphs across hosts (``lightstage keys``): a CURVE key pair per host, an allow-list.

Layout of the keys folder (``$LIGHTSTAGE_KEYS``, else ``~/.config/lightstage/keys``), in ZeroMQ's
certificate format (``zmq.auth``)::

    host.key            this host's public key (give it to the other hosts)
    host.key_secret     this host's secret key (0600; never leaves the host)
    allowed/NAME.key    the public key of host NAME, whose launcher may join (or lead) a graph with this one

A primary launcher admits only keys of ``allowed/``, and the host that proves
one is the host of that file's name; a joining launcher checks that the
primary proves ``allowed/PRIMARY.key``. The per-node keys of a run of the
graph are made by the primary and travel over that encrypted channel.
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

import zmq.auth
from zmq.utils import z85

from lightstage.nodes.runtime.gate import KeyPair

NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
#: ZeroMQ's Z85 alphabet (RFC 32/Z85): a CURVE public key is 32 bytes as 40 of these characters.
Z85_ALPHABET = frozenset(z85.Z85CHARS.decode())


class KeysError(RuntimeError):
    """A missing or unreadable key, with what to run."""


def keys_dir() -> Path:
    env = os.environ.get("LIGHTSTAGE_KEYS")
    return Path(env) if env else Path.home() / ".config" / "lightstage" / "keys"


def init(folder: Path | None = None, force: bool = False) -> Path:
    """Make this host's key pair (and an empty allow-list); return the public key's path."""
    folder = folder or keys_dir()
    (folder / "allowed").mkdir(parents=True, exist_ok=True)
    os.chmod(folder, 0o700)
    if (folder / "host.key_secret").exists() and not force:
        raise KeysError(f"{folder} already holds a host key pair (--force makes a new one; the other hosts then "
                        f"need the new public key)")
    public, secret = zmq.auth.create_certificates(str(folder), "host")
    os.chmod(secret, 0o600)
    return Path(public)


def host_keys(folder: Path | None = None) -> KeyPair:
    folder = folder or keys_dir()
    path = folder / "host.key_secret"
    if not path.exists():
        raise KeysError(f"this host has no key pair in {folder}: run `lightstage keys init` (and give the other "
                        f"hosts its host.key)")
    public, secret = zmq.auth.load_certificate(str(path))
    return KeyPair(public.decode(), secret.decode())


def allow(name: str, source: str, folder: Path | None = None) -> Path:
    """Allow host ``name``: ``source`` is its ``host.key`` file or its public key's 40 Z85 characters."""
    if not NAME_RE.match(name):
        raise KeysError(f"host name {name!r} must be a letter or _ followed by letters, digits or _")
    is_file = Path(source).is_file()
    if is_file:
        try:
            zmq.auth.load_certificate(source)
        except (ValueError, OSError) as exc:
            raise KeysError(f"{source} is not a ZeroMQ certificate: {exc}") from None
    elif len(source) != 40 or not set(source) <= Z85_ALPHABET:
        raise KeysError(f"{source!r} is neither a host.key file nor a 40-character Z85 public key (what "
                        f"`lightstage keys show` prints there; in single quotes: the shell takes some of its "
                        f"characters, such as $ & ( ) < >)")
    folder = folder or keys_dir()  # made only for a key that will go in it
    (folder / "allowed").mkdir(parents=True, exist_ok=True)
    target = folder / "allowed" / f"{name}.key"
    if is_file:
        shutil.copyfile(source, target)
        return target
    target.write_text(f"#   ZeroMQ CURVE Public Certificate of host {name}\nmetadata\ncurve\n"
                      f"    public-key = \"{source}\"\n")
    zmq.auth.load_certificate(str(target))  # what we wrote must read back
    return target


def allowed_keys(folder: Path | None = None) -> dict[str, str]:
    """host name -> public key, of ``allowed/``."""
    folder = (folder or keys_dir()) / "allowed"
    out = {}
    for path in sorted(folder.glob("*.key")) if folder.is_dir() else []:
        try:
            public, _ = zmq.auth.load_certificate(str(path))
        except (ValueError, OSError):
            continue
        out[path.stem] = public.decode()
    return out
