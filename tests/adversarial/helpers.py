"""Shared parts of the adversarial tests: a recorded session, damage to files, plain CLI runs."""

from __future__ import annotations

import json
import os
import shutil
import socket
import signal
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tests.conftest import ROOT

RECORD = """\
include:
  - file: {launch}/sim_capture.yaml
    args: {{output_dir: "{out}", resolution: 64}}
nodes:
  - name: recorder
    type: recorder
    params: {{output_dir: "{rec}", name: session, chunk_mb: 0.02}}
"""


def cli(*args, timeout=120, env=None, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "lightstage.tools.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env=env)


class Graph:
    """A `lightstage launch` process in its own run directory (for module-scoped fixtures)."""

    def __init__(self, launch_file: Path, *overrides: str, run_dir: Path | None = None, log: Path | None = None):
        self.run_dir = Path(run_dir or tempfile.mkdtemp(prefix="lsa-"))
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ, LIGHTSTAGE_RUN_DIR=str(self.run_dir))
        self.log_path = log or self.run_dir / "launch.log"
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen([sys.executable, "-m", "lightstage.tools.cli", "launch", str(launch_file), *overrides],
                                     cwd=ROOT, env=self.env, stdout=self._log, stderr=subprocess.STDOUT,
                                     start_new_session=True)

    @property
    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text()

    def client(self, timeout_s=60.0):
        from lightstage.tools.client import GraphClient, GraphError
        old = os.environ.get("LIGHTSTAGE_RUN_DIR")
        os.environ["LIGHTSTAGE_RUN_DIR"] = str(self.run_dir)
        try:
            deadline = time.monotonic() + timeout_s
            while True:
                try:
                    c = GraphClient()
                    c.wait_ready(timeout_s)
                    return c
                except GraphError:
                    if self.proc.poll() is not None or time.monotonic() > deadline:
                        raise AssertionError(f"graph never became ready:\n{self.output[-3000:]}")
                    time.sleep(0.1)
        finally:
            if old is None:
                os.environ.pop("LIGHTSTAGE_RUN_DIR", None)
            else:
                os.environ["LIGHTSTAGE_RUN_DIR"] = old

    def wait(self, timeout_s: float) -> int:
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"launcher still running after {timeout_s} s:\n{self.output[-3000:]}")

    def stop(self, timeout_s=15.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        return self.wait(timeout_s)

    def kill(self) -> None:
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.proc.wait(5)
        self._log.close()


def record_session(folder: Path) -> dict:
    """Capture one session of the sim graph at 64 px with a recorder (frames in chunks of their own, CRC'd).

    Returns {"file", "session", "live": maps folder}.
    """
    from lightstage.tools.verbs.capture import capture
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "record.yaml"
    path.write_text(RECORD.format(launch=ROOT / "launch", out=folder / "live", rec=folder / "rec"))
    g = Graph(path)
    try:
        res = capture(g.client(), maps=True, timeout_s=120)
        assert res["status"] == "complete" and "cam0" in res["maps"], res
        assert g.stop() == 0, g.output[-3000:]
    finally:
        g.kill()
    return {"file": folder / "rec" / "session.mcap", "session": res["session"],
            "live": folder / "live" / res["session"] / "cam0"}


def records(path: Path) -> list[tuple[int, int, int]]:
    """(offset, opcode, length) of the top-level records of an MCAP file."""
    data = path.read_bytes()
    out, pos = [], 8
    while pos + 9 <= len(data):
        op, n = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        out.append((pos, op, n))
        if op == 0x02:
            break
        pos += 9 + n
    return out


def chunk_with(path: Path, *want: bytes) -> tuple[int, int]:
    """(offset, length) of the first chunk record whose bytes contain all of ``want`` (uncompressed chunks)."""
    data = path.read_bytes()
    for pos, op, n in records(path):
        if op == 0x06 and all(w in data[pos:pos + 9 + n] for w in want):
            return pos, n
    raise AssertionError(f"no chunk holds {want!r}")


def chunk_holding_topic(path: Path, topic: str) -> int:
    """Offset of the first chunk record holding a message on ``topic`` (compressed chunks too)."""
    from lightstage.messages.recording import _channel, _chunk_records
    data = memoryview(path.read_bytes())
    channels = {}
    for pos, op, n in records(path):
        body = data[pos + 9:pos + 9 + n]
        if op == 0x04:
            cid, name, _enc, _meta = _channel(body)
            channels[cid] = name
        elif op == 0x06:
            for inner_op, inner in _chunk_records(body, f"@{pos}"):
                if inner_op == 0x04:
                    cid, name, _enc, _meta = _channel(inner)
                    channels[cid] = name
                elif inner_op == 0x05 and channels.get(struct.unpack_from("<H", inner, 0)[0]) == topic:
                    return pos
    raise AssertionError(f"no chunk holds a message on {topic!r}")


def copy(src: Path, dst: Path) -> Path:
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(src, dst)
    return dst


def json_out(proc) -> dict:
    return json.loads(proc.stdout)


class Forger:
    """A process-local publisher at another node's endpoint (after that node died): how a hostile local process
    gets into the graph. Its reliable socket takes any subscriber's credentials (a permissive ZAP handler)."""

    def __init__(self, endpoint: str):
        import threading

        import zmq
        self.zctx = zmq.Context()
        self.zap = self.zctx.socket(zmq.REP)
        self.zap.bind("inproc://zeromq.zap.01")
        self._stop = threading.Event()

        def allow():
            while not self._stop.is_set():
                if self.zap.poll(100):
                    v, rid, *_ = self.zap.recv_multipart()
                    self.zap.send_multipart([v, rid, b"200", b"OK", b"forger", b""])
        self._thread = threading.Thread(target=allow, daemon=True)
        self._thread.start()
        self.sock = self.zctx.socket(zmq.XPUB)
        self.sock.plain_server = True
        self.sock.zap_domain = b"lightstage-reliable"
        self.sock.setsockopt(zmq.SNDHWM, 100000)
        self.sock.bind(endpoint)

    def wait_for_subscriber(self, topic: str, timeout_s=15.0) -> None:
        """Until a subscriber of ``topic`` has reconnected here."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.sock.poll(100) and self.sock.recv() == b"\x01" + topic.encode():
                time.sleep(0.2)  # its other subscriptions (join markers) follow
                return
        raise AssertionError(f"no subscriber of {topic} reconnected to the forger")

    def send(self, frames) -> None:
        self.sock.send_multipart(frames, copy=False)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1)
        self.sock.close(linger=0)
        self.zap.close(linger=0)
        self.zctx.term()


def header_frames(topic: str, schema: str, body: dict, *, source: str, seq: int, session: str = "",
                  buffers=(), pub_id: int = 4242) -> list[bytes]:
    """A wire message built by hand (msgpack only), so it can carry what encode() refuses."""
    import msgpack
    header = {"schema": schema, "version": 1, "seq": seq, "capture_ns": time.time_ns(), "publish_ns": time.time_ns(),
              "source": source, "pub_id": pub_id, "session": session, "body": body,
              "buffers": [b[0] for b in buffers]}
    return [topic.encode(), msgpack.packb(header), *[b[1] for b in buffers]]


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return 0.0


def node(client, name: str) -> dict:
    return next(n for n in client.request("nodes") if n["name"] == name)


def wait_for(fn, timeout_s=20.0, poll_s=0.1):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = fn()
        if v:
            return v
        time.sleep(poll_s)
    raise AssertionError(f"condition not met within {timeout_s} s")


def zmtp_send_subscription(endpoint: str, topic: bytes, timeout_s: float = 5.0) -> str:
    """Speak ZMTP 3.0 (NULL mechanism) by hand as a SUB peer and send one subscription: what a hostile peer does
    without libzmq. Returns how the publisher ended the conversation ("closed" or "open")."""
    import struct as st
    path = endpoint.removeprefix("ipc://")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout_s)
    s.connect(path)
    greeting = b"\xff" + bytes(8) + b"\x7f" + bytes([3, 0]) + b"NULL".ljust(20, b"\0") + b"\0" + bytes(31)
    s.sendall(greeting)
    got = b""
    while len(got) < 64:
        chunk = s.recv(64 - len(got))
        if not chunk:
            return "closed"
        got += chunk
    ready = b"\x05READY" + b"\x0bSocket-Type" + st.pack(">I", 3) + b"SUB"
    s.sendall(bytes([0x04, len(ready)]) + ready)
    body = b"\x01" + topic
    try:
        s.sendall(b"\x02" + st.pack(">Q", len(body)) + body)
        s.settimeout(2.0)
        while s.recv(65536):
            pass
        return "closed"
    except (BrokenPipeError, ConnectionResetError):
        return "closed"
    except socket.timeout:
        return "open"
    finally:
        s.close()
