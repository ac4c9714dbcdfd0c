"""The light controller against fake hardware on ptys, inside a real capture graph."""

import time

import numpy as np
import pytest

from lightstage.messages.layouts import even_layout
from lightstage.messages.patterns import SETS, compile_program, pattern_set
from lightstage.nodes.light_controller import dmx
from lightstage.tools.verbs.capture import capture

GRAPH = """\
nodes:
  - name: lights
    type: light_controller
    required: true
    params:
      backend: {backend}
      serial_port: "{port}"
      dmx_ports: {dmx_ports}
      cameras: [cam0]
      frame_timeout_s: 20.0
      ack_timeout_s: 0.2
      retries: 2
      scene: {{name: sphere}}
  - name: cam0
    type: camera
    params: {{width: 96, height: 96, noise: false}}
  - name: separator
    type: separator
    params: {{end_grace_s: 0.3}}
  - name: roughness
    type: roughness
    params: {{output_dir: "{out}", end_grace_s: 0.3}}
"""

PROGRAM = compile_program(even_layout(), SETS["isotropic"], 16)
STEPS = [(pol, pat) for pol in ("cross", "parallel") for pat in pattern_set("isotropic")]


def run_graph(launch, tmp_path, backend="serial", port="", dmx_ports=()):
    text = GRAPH.format(backend=backend, port=port, dmx_ports=list(dmx_ports), out=tmp_path / "maps")
    la = launch(text)
    return la, la.wait_ready(60)


def status(client):
    return client.command("lights", "status")


def test_full_session(launch, tmp_path, fake_device):
    dev = fake_device()
    la, client = run_graph(launch, tmp_path, port=dev.path)
    out = capture(client, maps=True, timeout_s=120)
    assert out["status"] == "complete" and out["frames_received"] == 14 and out["retries"] == 0
    assert out["maps"]["cam0"]["complete"]
    levels = dev.events("levels")
    assert len(levels) == 15  # 14 steps, and bank 0 dark when the parallel bank lights up
    dark = levels.pop(7)
    assert dark["bank"] == 0 and not any(dark["levels"])
    for ev, (pol, pat) in zip(levels, STEPS):
        assert ev["bank"] == (0 if pol == "cross" else 1)
        assert ev["bits"] == 16
        assert np.array_equal(ev["levels"], PROGRAM.levels_of(pat)), pat
    assert dev.wait_for("off", 2)  # lights off when opened and when the session ended
    assert dev.events("set_timeout")[0]["ms"] == 2000
    assert not dev.events("duplicate")
    rc, _ = la.stop()
    assert rc == 0
    assert dev.events()[-1]["event"] == "off"  # and dark after the shutdown


def test_lost_ack_is_resent_and_applied_once(launch, tmp_path, fake_device):
    dev = fake_device("lightstage.tools.fake_devices.led_driver", "--drop-ack", "3")
    la, client = run_graph(launch, tmp_path, port=dev.path)
    out = capture(client, timeout_s=120)
    assert out["status"] == "complete"
    assert len(dev.events("dropped_ack")) == 1 and len(dev.events("duplicate")) == 1
    assert len(dev.events("levels")) == 15  # the resent SET_LEVELS was not applied twice
    counters = status(client)["counters"]
    assert counters["serial_resent"] == 1


def test_corrupted_reply_and_garbage(launch, tmp_path, fake_device):
    dev = fake_device("lightstage.tools.fake_devices.led_driver", "--corrupt-reply", "6", "--garbage-every", "4")
    la, client = run_graph(launch, tmp_path, port=dev.path)
    out = capture(client, timeout_s=120)
    assert out["status"] == "complete"
    assert dev.events("corrupted_reply")
    c = status(client)["counters"]
    assert c["serial_bad_frames"] >= 1 and c["serial_discarded_bytes"] > 0 and c["serial_resent"] >= 1
    assert len(dev.events("levels")) == 15


def test_device_vanishing_aborts_the_session_cleanly(launch, tmp_path, fake_device):
    dev = fake_device("lightstage.tools.fake_devices.led_driver", "--vanish-after", "5")
    la, client = run_graph(launch, tmp_path, port=dev.path)
    t0 = time.monotonic()
    out = capture(client, timeout_s=120)
    assert out["status"] == "aborted"
    assert dev.path in out["reason"] and "vanished" in out["reason"], out["reason"]
    # five steps were lit; the keepalive may notice the loss before the fifth frame's receipt arrives
    assert out["frames_received"] in (4, 5)
    assert time.monotonic() - t0 < 30
    # the node keeps running, says what is wrong, and refuses a new session clearly
    st = status(client)
    assert st["busy"] is False and st["device_ok"] is False
    from lightstage.tools.client import GraphError
    with pytest.raises(GraphError, match="cannot open LED driver|not available"):
        client.command("lights", "capture", {})
    # nothing captured was dropped silently: every frame the camera took reached the separator,
    # which reported each one as unpaired when the session ended
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        taken = client.request("topic_info", topic="cam0/frames")["publishers"][0]["out_msgs"]
        logs = client.request("logs", last=500)
        unpaired = [r for r in logs if r["event"] == "separator.unpaired"]
        if taken >= 4 and len(unpaired) == taken:
            break
        time.sleep(0.2)
    assert taken in (4, 5) and len(unpaired) == taken, (taken, [r["text"] for r in unpaired])
    assert any(r["event"] == "lights.session_aborted" for r in client.request("logs", last=500))


def test_dmx_output_byte_for_byte(launch, tmp_path, fake_device):
    u0 = fake_device("lightstage.tools.fake_devices.enttec")
    u1 = fake_device("lightstage.tools.fake_devices.enttec")
    la, client = run_graph(launch, tmp_path, backend="dmx", dmx_ports=[u0.path, u1.path])
    out = capture(client, timeout_s=120)
    assert out["status"] == "complete"
    expected = [[], []]

    def send(levels, bank):
        for u, data in enumerate(dmx.universe_frames(levels, bank, 2, 16)):
            expected[u].append(dmx.enttec_packet(data).hex())

    zero = np.zeros(156, np.uint16)
    send(zero, 0)  # dark when opened
    for pol, pat in STEPS:
        send(PROGRAM.levels_of(pat), 0 if pol == "cross" else 1)
    send(zero, 0)  # dark at the end
    for dev, exp in zip((u0, u1), expected):
        got = [e["hex"] for e in dev.wait_for("message", len(exp))]
        assert got[:len(exp)] == exp


def test_polarizer_rotator_switches_between_states(launch, tmp_path, fake_device):
    lights = fake_device("lightstage.tools.fake_devices.led_driver", "--banks", "1")
    rotator = fake_device("lightstage.tools.fake_devices.led_driver", "--banks", "1", "--name", "rotator")
    text = GRAPH.format(backend="serial", port=lights.path, dmx_ports=[], out=tmp_path / "maps").replace(
        "      retries: 2\n", f"      retries: 2\n      polarization_mode: rotator\n"
                               f"      rotator_port: \"{rotator.path}\"\n")
    la = launch(text)
    client = la.wait_ready(60)
    out = capture(client, timeout_s=120)
    assert out["status"] == "complete"
    assert [e["deg"] for e in rotator.events("rotate")] == [90.0, 0.0]  # cross, then parallel
    levels = lights.events("levels")
    assert len(levels) == 14 and all(e["bank"] == 0 for e in levels)
