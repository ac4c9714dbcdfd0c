"""Real processes, real sockets: delivery, slow joiners, supervision and shutdown."""

import json
import os
import re
import signal
import time

import pytest

from tests.conftest import pids_alive

PUBSUB = """\
transport: {transport}
nodes:
  - name: src
    type: synthetic_source
    params: {{count: {count}, width: 320, height: 240, rate_hz: {rate}}}
  - name: sink
    type: counting_sink
    remap: {{frames: /frames}}
    delivery: {{frames: {mode}}}
    params: {{summary_path: "{summary}", exit_after: {exit_after}, slow_s: {slow}}}
    required: true
"""


def pubsub(tmp_path, *, count=200, rate=0.0, mode="reliable", slow=0.0, exit_after=None, transport="ipc"):
    summary = tmp_path / "sink.json"
    text = PUBSUB.format(count=count, rate=rate, mode=mode, slow=slow, summary=summary, transport=transport,
                         exit_after=count if exit_after is None else exit_after)
    return text, summary


@pytest.mark.parametrize("transport", ["ipc", "tcp"])
def test_every_message_arrives_in_order(launch, tmp_path, transport):
    text, summary = pubsub(tmp_path, count=300, transport=transport)
    la = launch(text)
    assert la.wait(60) == 0, la.output
    s = json.loads(summary.read_text())
    assert s["count"] == 300 and s["unique_steps"] == 300 and s["steps_in_order"] and s["first_step"] == 0
    assert s["bad"] == 0, "image content changed on the way"
    assert s["topics"]["frames"]["drops"] == 0


def test_slow_joiner_gets_everything_published_after_ready(launch, tmp_path):
    """The sink starts 1.5 s late; the source publishes as soon as the graph is ready."""
    text, summary = pubsub(tmp_path, count=50)
    la = launch(text, env={"COUNTING_SINK_STARTUP_DELAY_S": "1.5"})
    assert la.wait(60) == 0, la.output
    s = json.loads(summary.read_text())
    assert s["count"] == 50 and s["first_step"] == 0 and s["topics"]["frames"]["drops"] == 0


def test_reliable_backpressure_slows_the_publisher_instead_of_dropping(launch, tmp_path):
    text, summary = pubsub(tmp_path, count=60, slow=0.02)
    la = launch(text)
    c = la.wait_ready()
    time.sleep(0.6)
    src = next(t for t in c.request("topics") if t["name"] == "frames")["publishers"][0]
    assert la.wait(60) == 0, la.output
    s = json.loads(summary.read_text())
    assert s["count"] == 60 and s["topics"]["frames"]["drops"] == 0
    # The sink takes 20 ms per frame, so after 0.6 s the source cannot be far ahead:
    # its queue (reliable_hwm on both ends) holds it back.
    assert src["out_msgs"] < 60, src


def test_latest_mode_counts_every_loss(launch, tmp_path):
    text, summary = pubsub(tmp_path, count=400, rate=200.0, mode="latest", slow=0.03, exit_after=0)
    la = launch(text)
    c = la.wait_ready()
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        info = c.request("topic_info", topic="frames")
        if info["publishers"][0]["out_msgs"] == 400:
            break
        time.sleep(0.2)
    time.sleep(1.5)  # two stats periods for the sink's counters to catch up
    info = c.request("topic_info", topic="frames")
    la.stop()
    s = json.loads(summary.read_text())
    f = s["topics"]["frames"]
    assert s["count"] < 400, "a slow latest-mode subscriber must skip messages"
    assert s["count"] == f["in_msgs"] - f["superseded"]
    sub = info["subscribers"][0]
    # Every published message is either received, counted as a gap, or (at the tail
    # of the stream, with no later message to show the gap) reported as behind.
    assert sub["in_msgs"] + sub["drops"] + sub["behind"] == 400
    assert sub["behind"] <= 10


def test_required_node_death_stops_the_graph(launch, tmp_path):
    text, summary = pubsub(tmp_path, count=0, rate=50.0)
    text = text.replace("exit_after: 0", "exit_after: 0, crash_after: 5")
    la = launch(text)
    c = la.wait_ready()
    pids = [n["pid"] for n in c.request("nodes")]
    rc = la.wait(30)
    assert rc == 1, la.output
    assert "required node sink exited (exit code 3)" in la.output
    deadline = time.monotonic() + 5
    while pids_alive(pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not pids_alive(pids)


def test_respawn_with_backoff_then_give_up(launch, tmp_path):
    text, summary = pubsub(tmp_path, count=0, rate=100.0)
    text = (text.replace("exit_after: 0", "exit_after: 0, crash_after: 5")
                .replace("required: true", "respawn: {max_restarts: 2, backoff_s: 0.1}"))
    la = launch(text)
    c = la.wait_ready()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        sink = next(n for n in c.request("nodes") if n["name"] == "sink")
        if sink["state"] == "failed":
            break
        time.sleep(0.1)
    assert sink["state"] == "failed" and sink["restarts"] == 2 and sink["exit_codes"] == [3, 3, 3], sink
    assert "respawn 1/2 in 0.10 s" in la.output and "respawn 2/2 in 0.20 s" in la.output
    src = next(n for n in c.request("nodes") if n["name"] == "src")
    assert src["state"] == "running"
    rc, _ = la.stop()
    assert rc == 1  # a node failed for good


def test_a_respawned_subscriber_is_ready_only_once_its_publisher_has_taken_its_subscription(launch, tmp_path):
    """The source is frozen (SIGSTOP) while the sink respawns: the new sink cannot have joined it, so it must
    not say it is ready (the launcher would announce the restart, and whatever the others publish at once,
    a session captured again, would pass it by). Once the source runs again it confirms the join."""
    text, _ = pubsub(tmp_path, count=0, rate=100.0, exit_after=0)
    la = launch(text.replace("required: true", "respawn: {max_restarts: 1, backoff_s: 0.1}"))
    c = la.wait_ready()
    nodes = lambda: {n["name"]: n for n in c.request("nodes")}  # noqa: E731
    src = nodes()["src"]["pid"]
    os.kill(src, signal.SIGSTOP)
    try:
        os.kill(nodes()["sink"]["pid"], signal.SIGKILL)
        deadline = time.monotonic() + 20
        while "[sink] node.start" not in la.output.partition("respawn 1/1")[2]:  # the new sink is up
            assert time.monotonic() < deadline, la.output[-3000:]
            time.sleep(0.05)
        time.sleep(1.0)  # the old code was ready by now: its own publications' joins take milliseconds
        assert not nodes()["sink"]["ready"], "ready before the frozen source could have taken its subscription"
    finally:
        os.kill(src, signal.SIGCONT)
    deadline = time.monotonic() + 15
    while not nodes()["sink"]["ready"]:
        assert time.monotonic() < deadline, la.output[-3000:]
        time.sleep(0.05)
    assert "join_unconfirmed" not in la.output


def test_a_long_on_start_does_not_count_against_the_wait_for_confirmations(launch, tmp_path):
    """The sink's on_start takes 1.5 s, longer than its join_timeout_s of 1 s: its publisher's confirmation
    waits unread meanwhile, so the wait starts when the node starts reading, and nothing is reported."""
    text, summary = pubsub(tmp_path, count=20)
    text = text.replace("summary_path:", "join_timeout_s: 1.0, summary_path:")
    la = launch(text, env={"COUNTING_SINK_ON_START_DELAY_S": "1.5"})
    assert la.wait(60) == 0, la.output[-3000:]
    assert "join_unconfirmed" not in la.output, la.output[-3000:]
    assert json.loads(summary.read_text())["count"] == 20


def test_a_node_that_ends_for_good_before_the_graph_is_ready_is_not_waited_for(launch, tmp_path):
    """The recorder cannot write its folder and exits at its start, while the sink's on_start still runs: the graph
    is ready without it (it was never ready: every node was waited for, that one for ever) and says so, and the
    source's frames reach the sink."""
    text, summary = pubsub(tmp_path, count=20)
    folder = tmp_path / "a-file" / "recordings"
    text += "  - name: rec\n    type: recorder\n    params: {output_dir: \"%s\", topics: [/frames]}\n" % folder
    (tmp_path / "a-file").write_text("not a folder")
    la = launch(text, env={"COUNTING_SINK_ON_START_DELAY_S": "1.5"})
    rc = la.wait(60)
    out = la.output
    assert "recorder.cannot_write" in out and "node rec exited (exit code 1)" in out, out[-3000:]
    assert out.index("node rec exited") < out.index("graph ready"), out[-3000:]  # gone before the graph was ready
    assert "graph ready: 2 nodes" in out and "without rec (exited, exit code 1)" in out, out[-3000:]
    assert json.loads(summary.read_text())["count"] == 20
    assert rc == 1, out[-3000:]  # a node failed


def test_a_graph_that_is_not_ready_says_which_nodes_it_waits_for(launch, tmp_path):
    """The sink takes 11 s to come up: 10 s after its start the launcher names it, and the source that waits for
    it (it was silent until the graph was ready); once the sink is up the graph is ready and nothing more is said."""
    text, summary = pubsub(tmp_path, count=5)
    la = launch(text, env={"COUNTING_SINK_IMPORT_DELAY_S": "11"})
    assert la.wait(60) == 0, la.output[-3000:]
    out = la.output
    (line,) = [ln for ln in out.splitlines() if "launch.not_ready" in ln]
    assert re.search(r"graph not ready 1\d s after its start; waiting for ", line), line
    assert "src (up; waits for its subscriber sink, not up yet)" in line, line
    assert re.search(r"sink \(not up \d+ s after its start \(importing, opening a device, stuck\?\)\)", line), line
    assert out.index("launch.not_ready") < out.index("graph ready")
    assert json.loads(summary.read_text())["count"] == 5


def test_sigint_stops_every_node_within_2_s(launch, tmp_path):
    text, _ = pubsub(tmp_path, count=0, rate=100.0, exit_after=0)
    la = launch(text)
    c = la.wait_ready()
    pids = [n["pid"] for n in c.request("nodes")]
    # One node alone: SIGINT -> it flushes, closes and exits within 2 s.
    sink_pid = next(n["pid"] for n in c.request("nodes") if n["name"] == "sink")
    t0 = time.monotonic()
    os.kill(sink_pid, signal.SIGINT)
    while pids_alive([sink_pid]) and time.monotonic() - t0 < 5:
        time.sleep(0.01)
    assert time.monotonic() - t0 < 2.0
    rc, elapsed = la.stop(signal.SIGINT)
    assert not pids_alive(pids)
    assert elapsed < 2.5, f"graph took {elapsed:.2f} s to stop"
    assert "escalating" not in la.output


TWO_SINKS = """\
nodes:
  - name: src
    type: synthetic_source
    params: {{count: 0, width: 64, height: 48, rate_hz: 100.0}}
  - name: sink
    type: counting_sink
    remap: {{frames: /frames}}
    params: {{exit_after: {exit_after}}}
    required: true
  - name: other
    type: counting_sink
    remap: {{frames: /frames}}
    params: {{exit_after: 0}}
"""


def _wait_for(la, text: str, timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    while text not in la.output:
        assert time.monotonic() < deadline, f"no {text!r} in the launcher's output:\n{la.output[-3000:]}"
        time.sleep(0.01)


def test_a_signal_while_the_graph_stops_on_its_own_is_not_an_impatient_second_one(launch, tmp_path):
    """The required sink's exit stops the graph; a Ctrl-C during that stop (the others are still in their
    on_stop, 1.5 s) is the user's first: the nodes get their time, nothing is escalated to SIGTERM."""
    la = launch(TWO_SINKS.format(exit_after=20), env={"COUNTING_SINK_STOP_DELAY_S": "1.5"})
    _wait_for(la, "stopping graph")
    time.sleep(0.3)  # into the other sink's slow stop
    la.proc.send_signal(signal.SIGINT)
    assert la.wait(15) == 0, la.output[-3000:]
    assert "escalating" not in la.output, la.output[-3000:]


def test_a_second_signal_skips_the_wait_for_the_nodes(launch, tmp_path):
    """Ctrl-C stops the graph and waits for its nodes (the sinks take 5 s in on_stop); a second Ctrl-C
    escalates to SIGTERM at once instead of after the SIGINT stage's wait."""
    la = launch(TWO_SINKS.format(exit_after=0), env={"COUNTING_SINK_STOP_DELAY_S": "5.0"})
    la.wait_ready()
    la.proc.send_signal(signal.SIGINT)
    _wait_for(la, "stopping graph")
    time.sleep(0.5)
    assert "escalating" not in la.output  # the first signal: the nodes are being given their time
    t0 = time.monotonic()
    la.proc.send_signal(signal.SIGINT)
    _wait_for(la, "escalating")
    assert time.monotonic() - t0 < 1.0, "the second signal should skip the SIGINT stage's 2.5 s"
    assert la.wait(10) is not None


def test_sigkill_of_the_launcher_leaves_no_process(launch, tmp_path):
    text, _ = pubsub(tmp_path, count=0, rate=100.0, exit_after=0)
    la = launch(text)
    c = la.wait_ready()
    pids = [n["pid"] for n in c.request("nodes")]
    assert len(pids_alive(pids)) == 2
    la.proc.kill()  # SIGKILL the launcher only, not its children
    la.proc.wait(5)
    deadline = time.monotonic() + 5
    while pids_alive(pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not pids_alive(pids), "nodes outlived their launcher"
