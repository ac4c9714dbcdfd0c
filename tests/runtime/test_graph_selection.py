"""Which running graph a verb talks to when it is not given ``--graph`` (``tools/client.find_graph``).

The registry is real: entries in a private run directory, written as the launcher writes them, with this
process's pid so they count as alive.
"""

import os

import pytest

from lightstage.tools.client import GraphError, find_graph
from lightstage.tools.launch.registry import run_base, write_entry


@pytest.fixture
def registry(tmp_path, monkeypatch):
    monkeypatch.setenv("LIGHTSTAGE_RUN_DIR", str(tmp_path))

    def add(gid, types, attached_to="", file=None):
        d = run_base() / gid
        d.mkdir()
        write_entry(d, {"graph_id": gid, "pid": os.getpid(), "query": f"ipc://{d}/q", "file": file or f"{gid}.yaml",
                        "node_types": sorted(types), "attached_to": attached_to, "run_dir": str(d)})
    return add


def test_capture_picks_the_graph_with_a_light_controller_and_says_so(registry):
    registry("main", {"light_controller", "camera", "separator", "roughness"})
    registry("rec", {"recorder"}, attached_to="main", file="<bag record>")
    said = []
    assert find_graph(needs="light_controller", say=said.append)["graph_id"] == "main"
    assert said == ["using graph main (main.yaml): the one with a light_controller node"]


def test_without_a_need_a_graph_wins_over_the_graphs_attached_to_it(registry):
    registry("main", {"light_controller", "camera"})
    registry("rec", {"recorder"}, attached_to="main")
    registry("rec2", {"recorder"}, attached_to="main")
    said = []
    assert find_graph(say=said.append)["graph_id"] == "main"
    assert said == ["using graph main (main.yaml): 2 graph(s) attached to it"]


def test_two_graphs_that_fit_are_refused_with_the_ones_that_fit(registry):
    registry("a", {"light_controller"})
    registry("b", {"light_controller"})
    registry("r", {"recorder"}, attached_to="a")
    with pytest.raises(GraphError, match=r"with a light_controller node; pick one with --graph ID: a \(a.yaml\), "
                                         r"b \(b.yaml\)$"):
        find_graph(needs="light_controller")


def test_no_graph_has_the_needed_node(registry):
    registry("a", {"recorder"})
    registry("b", {"player"})
    with pytest.raises(GraphError, match="no running graph has a light_controller node"):
        find_graph(needs="light_controller")


def test_an_explicit_id_and_a_single_graph_need_no_choice(registry):
    registry("only", {"recorder"})
    said = []
    assert find_graph(needs="light_controller", say=said.append)["graph_id"] == "only"  # the node check says why
    assert find_graph("only", say=said.append)["graph_id"] == "only" and said == []
