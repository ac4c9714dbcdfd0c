"""Shared fixtures: a private run directory and real launched graphs."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session", autouse=True)
def private_cache(tmp_path_factory):
    """Lookup tables are cached per test run, never in the user's cache; the run's workers share it (a table is
    built once, not once per worker)."""
    base = tmp_path_factory.getbasetemp()
    d = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "lightstage-cache"
    d.mkdir(exist_ok=True)
    old = os.environ.get("LIGHTSTAGE_CACHE_DIR")
    os.environ["LIGHTSTAGE_CACHE_DIR"] = str(d)
    yield d
    if old is None:
        os.environ.pop("LIGHTSTAGE_CACHE_DIR", None)
    else:
        os.environ["LIGHTSTAGE_CACHE_DIR"] = old


@pytest.fixture
def short_dir():
    """A new folder of a short path for each call (ipc socket paths are limited to ~107 bytes; pytest's own
    folders are longer under the suite's parallel workers), removed after the test."""
    made = []

    def make() -> Path:
        made.append(Path(tempfile.mkdtemp(prefix="lst-")))
        return made[-1]
    yield make
    for d in made:
        shutil.rmtree(d, ignore_errors=True)


@pytest.fixture
def run_dir(monkeypatch, short_dir):
    """A private LIGHTSTAGE_RUN_DIR."""
    d = short_dir()
    monkeypatch.setenv("LIGHTSTAGE_RUN_DIR", str(d))
    yield d


class Launched:
    """A `lightstage launch` subprocess with its output captured to a file."""

    def __init__(self, launch_file: Path, overrides: list[str], env: dict, log: Path):
        self.log_path = log
        self._log = open(log, "w")
        self.proc = subprocess.Popen([sys.executable, "-m", "lightstage.tools.cli", "launch", str(launch_file), *overrides],
                                     cwd=ROOT, env=env, stdout=self._log, stderr=subprocess.STDOUT,
                                     start_new_session=True)
        self._client = None

    @property
    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text()

    def client(self, timeout_s: float = 20.0):
        from lightstage.tools.client import GraphClient, GraphError
        deadline = time.monotonic() + timeout_s
        while self._client is None:
            try:
                self._client = GraphClient()
            except GraphError:
                if time.monotonic() > deadline or self.proc.poll() is not None:
                    raise AssertionError(f"graph never registered:\n{self.output}")
                time.sleep(0.05)
        return self._client

    def wait_ready(self, timeout_s: float = 30.0):
        c = self.client(timeout_s)
        c.wait_ready(timeout_s)
        return c

    def wait(self, timeout_s: float) -> int:
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"launcher still running after {timeout_s} s:\n{self.output[-4000:]}")

    def stop(self, sig=signal.SIGINT, timeout_s: float = 10.0) -> tuple[int, float]:
        t0 = time.monotonic()
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        rc = self.wait(timeout_s)
        return rc, time.monotonic() - t0

    def kill(self) -> None:
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.proc.wait(5)
        self._log.close()


@pytest.fixture
def launch(run_dir, tmp_path):
    """launch(yaml_text_or_path, *overrides, env=None) -> Launched; everything is killed at teardown."""
    started: list[Launched] = []

    def _launch(source, *overrides, env=None) -> Launched:
        if isinstance(source, Path):
            path = source
        else:
            path = tmp_path / f"graph{len(started)}.yaml"
            path.write_text(textwrap.dedent(source))
        full_env = dict(os.environ, **(env or {}))
        la = Launched(path, list(overrides), full_env, tmp_path / f"launch{len(started)}.log")
        started.append(la)
        return la

    yield _launch
    for la in started:
        la.kill()


def pids_alive(pids) -> list[int]:
    alive = []
    for pid in pids:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            continue
        # a zombie is dead for our purpose
        try:
            with open(f"/proc/{pid}/stat") as fh:
                if fh.read().split(")")[-1].split()[0] == "Z":
                    continue
        except OSError:
            continue
        alive.append(pid)
    return alive


def pytest_addoption(parser):
    parser.addoption("--run-soak", action="store_true", help="also run long soak tests (make soak)")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--run-soak"):
        return
    skip = pytest.mark.skip(reason="soak test: run with `make soak`")
    for item in items:
        if "soak" in item.keywords:
            item.add_marker(skip)
