"""The one rule that keeps the rooms apart, checked on the source: tools -> nodes -> messages, and nodes never
import each other (only ``nodes.runtime``, the shared node process).

The rooms install as ``lightstage.nodes``, ``lightstage.messages`` and ``lightstage.tools``; the rule reads
imports without that prefix, and a bare ``import nodes`` (which works only from the checkout) is an error."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


ROOMS = ("messages", "nodes", "tools")
PREFIX = "lightstage."


def absolute_imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            # `from lightstage import nodes` imports the room itself
            out |= {f"{PREFIX}{a.name}" for a in node.names} if node.module == "lightstage" else {node.module}
    return out


def imports(path: Path) -> set[str]:
    """The project's own imports of ``path``, named by room (``nodes.camera``, not ``lightstage.nodes.camera``)."""
    return {m.removeprefix(PREFIX) for m in absolute_imports(path) if m.startswith(PREFIX)}


def test_rooms_are_imported_under_the_distribution_name():
    for folder in (*ROOMS, "tests"):
        for path in (ROOT / folder).rglob("*.py"):
            bare = {m for m in absolute_imports(path) if m.split(".")[0] in ROOMS}
            assert not bare, f"{path.relative_to(ROOT)} imports {sorted(bare)}: write lightstage.<room>"


def test_messages_import_neither_nodes_nor_tools():
    for path in (ROOT / "messages").rglob("*.py"):
        bad = {m for m in imports(path) if m.split(".")[0] in ("nodes", "tools")}
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_nodes_import_only_messages_the_runtime_and_themselves():
    for path in (ROOT / "nodes").rglob("*.py"):
        room = path.relative_to(ROOT / "nodes").parts[0]
        for m in imports(path):
            parts = m.split(".")
            if parts[0] == "tools":
                raise AssertionError(f"{path.relative_to(ROOT)} imports {m}: nodes never import tools")
            if parts[0] == "nodes" and len(parts) > 1 and parts[1] not in (room, "runtime"):
                raise AssertionError(f"{path.relative_to(ROOT)} imports {m}: nodes never import each other")
