import json
import subprocess
import sys
import time

import pytest

from tests.conftest import ROOT


class FakeDevice:
    def __init__(self, module: str, args: list[str], record):
        self.record_path = record
        self.proc = subprocess.Popen([sys.executable, "-m", module, "--record", str(record), *args], cwd=ROOT,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.path = self.proc.stdout.readline().strip()
        assert self.path.startswith("/dev/"), self.proc.stderr.read()

    def events(self, kind=None) -> list[dict]:
        try:
            ev = json.loads(self.record_path.read_text())
        except (OSError, ValueError):
            return []
        return [e for e in ev if kind is None or e["event"] == kind]

    def wait_for(self, kind, count=1, timeout_s=10.0):
        deadline = time.monotonic() + timeout_s
        while len(self.events(kind)) < count and time.monotonic() < deadline:
            time.sleep(0.05)
        return self.events(kind)

    def stop(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()


@pytest.fixture
def fake_device(tmp_path):
    devices = []

    def start(module="lightstage.tools.fake_devices.led_driver", *args):
        d = FakeDevice(module, list(args), tmp_path / f"device{len(devices)}.json")
        devices.append(d)
        return d

    yield start
    for d in devices:
        d.stop()
