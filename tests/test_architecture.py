"""The one rule that keeps the rooms apart, checked on the source: tools -> nodes -> messages, and nodes never
import each other (only ``nodes.runtime``, the shared node process)."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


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
