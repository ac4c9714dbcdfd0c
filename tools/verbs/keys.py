"""`lightstage keys init | show | allow NAME KEY | list`: this host's key pair and the hosts it trusts."""

from __future__ import annotations

import argparse

from lightstage.tools.launch import keys
from .common import fail


def register(sub) -> None:
    p = sub.add_parser("keys", help="host keys for graphs across hosts (CURVE)",
                       description=keys.__doc__.split("\n\n")[0])
    verbs = p.add_subparsers(dest="keys_verb", metavar="VERB", required=True)
    i = verbs.add_parser("init", help="make this host's key pair")
    i.add_argument("--force", action="store_true", help="replace an existing key pair")
    i.set_defaults(func=_init)
    verbs.add_parser("show", help="print this host's public key").set_defaults(func=_show)
    a = verbs.add_parser("allow", help="trust another host's launcher", usage="%(prog)s [-h] name key")
    a.add_argument("name", help="the host's name in launch files")
    # A Z85 key may begin with '-' (about one in 82 does), which argparse would take for an option: the key is
    # whatever follows the name, verbatim.
    a.add_argument("key", nargs=argparse.REMAINDER, metavar="key",
                   help="its host.key file, or its 40-character public key (quoted: it holds shell characters)")
    a.set_defaults(func=_allow)
    verbs.add_parser("list", help="the hosts this one trusts").set_defaults(func=_list)


def _init(args) -> int:
    try:
        path = keys.init(force=args.force)
    except keys.KeysError as exc:
        return fail(str(exc))
    print(f"made this host's key pair; give the other hosts {path} (there: lightstage keys allow THIS_HOST {path.name})")
    print(keys.host_keys().public)
    return 0


def _show(args) -> int:
    try:
        print(keys.host_keys().public)
    except keys.KeysError as exc:
        return fail(str(exc))
    return 0


def _allow(args) -> int:
    if len(args.key) != 1:
        return fail(f"keys allow takes one key after the host's name, got {len(args.key)}: {args.key}")
    try:
        path = keys.allow(args.name, args.key[0])
    except keys.KeysError as exc:
        return fail(str(exc))
    print(f"host {args.name} allowed ({path})")
    return 0


def _list(args) -> int:
    allowed = keys.allowed_keys()
    if not allowed:
        print(f"no host allowed yet ({keys.keys_dir() / 'allowed'})")
    for name, public in allowed.items():
        print(f"{name}  {public}")
    return 0
