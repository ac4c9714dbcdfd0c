"""`bag record` where it cannot write: a folder that cannot exist, a full disk, a disk that fills mid-recording."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time

import pytest

from lightstage.messages.recording import open_recording
from tests.adversarial.helpers import wait_for
from tests.adversarial.registry import case
from tests.conftest import ROOT
from lightstage.tools.verbs.capture import capture

SIM = ROOT / "launch" / "sim_capture.yaml"


@pytest.fixture
def tmpfs(tmp_path):
    """A real, small file system: a tmpfs mount (root only)."""
    mounts = []

    def make(size: str):
        d = tmp_path / f"fs{len(mounts)}"
        d.mkdir()
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(d)], capture_output=True)
        if r.returncode:
            pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
        mounts.append(d)
        return d
    yield make
    for d in mounts:
        subprocess.run(["umount", "-l", str(d)], capture_output=True)


def bag_record(*args):
    return subprocess.Popen([sys.executable, "-m", "lightstage.tools.cli", "bag", "record", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=dict(os.environ))


@case("recorder", "`bag record -o FILE/sub` (a folder that cannot be made: its parent is a file)", "the recorder "
      "says \"cannot record to …: Not a directory\" and exits 1; `bag record` exits 1 at once (it used to run on "
      "with no writer, a traceback per message, exit 0)")
def test_record_into_a_folder_that_cannot_exist(launch, tmp_path):
    la = launch(SIM, "resolution:=32", f"output_dir:={tmp_path / 'maps'}")
    la.wait_ready(60)
    (tmp_path / "file").write_text("x")
    p = bag_record("-o", str(tmp_path / "file" / "sub"))
    out, _ = p.communicate(timeout=30)
    assert p.returncode == 1, out
    assert "cannot record to" in out and "Not a directory" in out and "Traceback" not in out


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to mount a tmpfs")
@case("recorder", "`bag record` onto a full disk (a 16 KiB tmpfs)", "\"No space left on device\", the recorder and "
      "`bag record` exit 1")
def test_record_onto_a_full_disk(launch, tmp_path, tmpfs):
    la = launch(SIM, "resolution:=32", f"output_dir:={tmp_path / 'maps'}")
    la.wait_ready(60)
    fs = tmpfs("16k")
    (fs / "filler").write_bytes(os.urandom(12 << 10))
    p = bag_record("-o", str(fs))
    out, _ = p.communicate(timeout=30)
    assert p.returncode == 1 and "No space left on device" in out and "Traceback" not in out, out


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to mount a tmpfs")
@case("recorder", "the disk fills up in the middle of a `bag record` of repeated captures (a 1 MiB tmpfs)",
      "`recorder.write_failed` naming the file and ENOSPC, then the recorder stops and `bag record` exits 1; its last "
      "line says how many messages are in the file and how many received are not, and the file holds exactly that "
      "many; no capture claims a session the recorder did not hold (they used to log one line, then silence, counts "
      "disagreeing)")
def test_disk_full_mid_recording(launch, tmp_path, tmpfs):
    la = launch(SIM, "resolution:=48", f"output_dir:={tmp_path / 'maps'}")
    client = la.wait_ready(60)
    fs = tmpfs("1m")
    p = bag_record("-a", "-o", str(fs), "--name", "full")
    from lightstage.tools.launch.registry import running_graphs
    wait_for(lambda: any(g.get("attached_to") == client.info["graph_id"] and g.get("ready") for g in running_graphs()),
             timeout_s=30)
    claims = []
    deadline = time.monotonic() + 120
    while p.poll() is None and time.monotonic() < deadline:
        res = capture(client, maps=False, timeout_s=60)
        claims.append(res)
    out, _ = p.communicate(timeout=30)
    assert p.returncode == 1, out[-3000:]
    assert "recorder.write_failed" in out and "No space left on device" in out and "Traceback" not in out
    m = re.search(r"(\d+) messages in 1 file\(s\); (\d+) received messages are not in them", out)
    assert m, out[-3000:]
    in_file = int(m.group(1))
    from lightstage.messages.recording import recover
    counts = recover(fs / "full.mcap", tmp_path / "read.mcap")  # the file was cut short: read what it holds
    assert counts["messages"] == in_file, (counts, in_file)
    assert sum(1 for _ in open_recording(tmp_path / "read.mcap").messages()) == in_file
    last = claims[-1]
    assert not last.get("recorded"), "the session the recorder failed on is not claimed as recorded"
