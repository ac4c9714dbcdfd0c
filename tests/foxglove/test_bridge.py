"""The foxglove_bridge node against a client written to the Foxglove WebSocket protocol's published spec
(JSON ``serverInfo``/``advertise``, a JSON ``subscribe``, binary message data
``[0x01][u32 subscription][u64 log time][payload]``), with the protobuf decoded from the schema the server
advertises, and the pixels checked against the simulator's own photograph of the same step. The SDK's server
(0.30) accepts only the ``foxglove.sdk.v1`` subprotocol (``foxglove.websocket.v1`` is refused with HTTP 400);
these ops and frames are the same in it."""

import asyncio
import base64
import json
import struct
import time

import numpy as np

from lightstage.messages.layouts import even_layout
from lightstage.messages.patterns import pattern_set
from lightstage.nodes.camera.sim.rig import SensorParams, SimRig
from lightstage.nodes.camera.sim.scenes import SimCamera
from tests.conftest import ROOT
from lightstage.tools.console_screenshot import free_port
from lightstage.tools.verbs.capture import capture

GRAPH = """\
include:
  - file: {launch}/sim_capture.yaml
    args: {{output_dir: "{out}", resolution: 64}}
nodes:
  - name: bridge
    type: foxglove_bridge
    params: {{port: {port}, topics: ["cam0/frames", "lights/state", "lights/session"]}}
"""


def message_class(schema_b64: str, name: str):
    """The protobuf class of ``name`` from an advertised FileDescriptorSet (not from any package's code)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


async def watch(port: int, topics: set, start_session, session_running, want_frames: int, timeout_s: float):
    """Subscribe to ``topics``, then start sessions until ``want_frames`` photographs came through with their
    metadata (each on a channel of its own, so either may be the one lost). The
    protocol has no subscribe acknowledgement and the bridge's subscription is latest-mode, so one session
    may come through short (its first frames published before the server took the subscription, later
    ones superseded on a loaded machine: seen as 5 of 14 in CI); another session starts once the last one
    has ended, never while it runs."""
    import websockets
    channels, subscribed, got = {}, {}, []
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                                  max_size=None) as ws:
        assert ws.subprotocol == "foxglove.sdk.v1"
        deadline = time.monotonic() + timeout_s
        started = False

        def complete() -> int:  # photographs that came with their metadata
            stamps = {topic: {g[1] for g in got if g[0] == topic} for topic in ("cam0/frames", "cam0/frames/meta")}
            return len(stamps["cam0/frames"] & stamps["cam0/frames/meta"])

        while time.monotonic() < deadline and complete() < want_frames:
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout=1.0)
            except asyncio.TimeoutError:
                raw = None
                if started and not session_running():  # a quiet second, the session over: another one
                    start_session()
            if isinstance(raw, str):
                op = json.loads(raw)
                if op["op"] == "advertise":
                    for ch in op["channels"]:
                        channels[ch["id"]] = ch
                        if ch["topic"] in topics and ch["id"] not in subscribed.values():
                            sid = len(subscribed) + 1
                            subscribed[sid] = ch["id"]
                            await ws.send(json.dumps({"op": "subscribe",
                                                      "subscriptions": [{"id": sid, "channelId": ch["id"]}]}))
            elif isinstance(raw, bytes) and raw[0] == 0x01:
                sid, log_time = struct.unpack_from("<IQ", raw, 1)
                ch = channels[subscribed[sid]]
                got.append((ch["topic"], log_time, ch, raw[13:]))
            if len(subscribed) == len(topics) and not started:
                started = True
                start_session()  # every channel is advertised and subscribed: now the frames of a session
    return got


def test_bridge_serves_frames_as_raw_images_and_state_as_json(launch, tmp_path):
    port = free_port()
    la = launch(GRAPH.format(launch=ROOT / "launch", out=tmp_path / "maps", port=port))
    client = la.wait_ready(60)
    # sessions until the bridge has made its channels (a latest-mode subscriber may join after the first)
    deadline = time.monotonic() + 60
    while True:
        assert capture(client, timeout_s=120)["status"] == "complete"
        time.sleep(1.2)  # a Stats period
        bridge = {n["name"]: n for n in client.request("nodes")}["bridge"]
        if ((bridge.get("stats") or {}).get("extra") or {}).get("channels", 0) >= 3:
            break
        assert time.monotonic() < deadline, bridge
    sessions = []

    def session_running() -> bool:
        return client.command("lights", "result", {"session": sessions[-1]})["status"] == "running"

    got = asyncio.run(watch(port, {"cam0/frames", "cam0/frames/meta", "lights/state"},
                            lambda: sessions.append(capture(client, wait=False)["session"]), session_running,
                            6, 90))
    assert sessions, "the channels were never all advertised"
    assert len(sessions) <= 5, f"{len(sessions)} sessions for 6 frames: the bridge loses most of each"
    frames = [g for g in got if g[0] == "cam0/frames"]
    metas = {g[1]: json.loads(g[3]) for g in got if g[0] == "cam0/frames/meta"}
    states = [json.loads(g[3]) for g in got if g[0] == "lights/state"]
    assert len(frames) >= 6 and states and all(len(s["levels"]) == 156 for s in states)
    cam = SimCamera(64, 64)
    patterns = pattern_set("isotropic")
    rigs = {sid: SimRig(sid, "cam0", cam, even_layout(), patterns, 16, {"name": "orange"}, SensorParams())
            for sid in sessions}
    checked = 0
    for topic, log_time, ch, payload in frames:
        assert ch["schemaName"] == "foxglove.RawImage" and ch["encoding"] == "protobuf"
        img = message_class(ch["schema"], "foxglove.RawImage").FromString(payload)
        meta = metas.get(log_time)
        if meta is None:
            continue
        rig = rigs[meta["session"]]  # a frame of a session this test did not start is a failure too
        assert (img.width, img.height, img.encoding, img.step) == (64, 64, "rgb8", 3 * 64)
        assert img.timestamp.seconds * 10**9 + img.timestamp.nanos == meta["capture_ns"]
        truth = rig.photograph(meta["step"], meta.get("attempt", 0), meta["pattern"], meta["polarization"],
                               rig.program.levels_of(meta["pattern"]))
        assert np.array_equal(np.frombuffer(img.data, np.uint8).reshape(64, 64, 3), (truth >> 8).astype(np.uint8))
        checked += 1
    assert checked >= 6, (len(frames), len(metas))  # the watch ran until 6 came with their metadata
    nodes = {n["name"]: n for n in client.request("nodes")}
    assert nodes["bridge"]["healthy"]
