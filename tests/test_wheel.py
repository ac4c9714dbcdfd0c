"""The built wheel, installed into a fresh virtual environment, runs the graph from any folder.

Before the rooms were packaged as ``lightstage.*``, the wheel shipped no launch files (``lightstage launch
sim_capture`` failed with "cannot read launch file" outside the checkout) and installed top-level packages
named ``tools``, ``nodes`` and ``messages``.

The wheel is built from a copy of the source (as pip builds an sdist) and installed with ``--no-deps``
into a venv that sees this environment's third-party packages through a ``.pth`` line: the test checks
what the wheel ships, not the package index (installing opencv, depthai and scipy again would take
minutes). A plain ``.pth`` path entry does not run the ``.pth`` files inside it, so the checkout's
editable finder stays out of the fresh venv; the test checks that nothing is imported from the checkout.
"""

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SKIP = shutil.ignore_patterns(".git", ".venv", "build", "*.egg-info", "__pycache__", ".pytest_cache",
                              ".hypothesis", "captures", "out", "recordings")
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    src = tmp_path_factory.mktemp("src") / "lightstage"
    shutil.copytree(ROOT, src, ignore=SKIP)
    dist = tmp_path_factory.mktemp("dist")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", str(dist), str(src)],
                   check=True, capture_output=True, timeout=240)
    (path,) = dist.glob("lightstage-*.whl")
    return path


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> Path:
    env = tmp_path_factory.mktemp("venv")
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env)], check=True, timeout=60)
    python = env / "bin" / "python"
    purelib = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             check=True, capture_output=True, text=True).stdout.strip()
    Path(purelib, "third_party.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet", "--no-deps",
                    str(wheel)], check=True, capture_output=True, timeout=240)
    return env


def clean_env(run_dir: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return env | {"LIGHTSTAGE_RUN_DIR": str(run_dir)}


def test_wheel_has_one_top_level_name_and_the_launch_files(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert top == {"lightstage"}, top
    shipped = {n.removeprefix("lightstage/launch/") for n in names if n.startswith("lightstage/launch/")}
    assert shipped == {p.name for p in (ROOT / "launch").glob("*.yaml")}
    assert "lightstage/messages/RECORDING.md" in names  # docs the CLI points at
    assert "lightstage/nodes/console/page.html" in names  # what the console serves


def test_installed_wheel_imports_nothing_from_the_checkout(venv, tmp_path, short_dir):
    where = subprocess.run([str(venv / "bin" / "python"), "-c",
                            "import lightstage.tools.cli as c, lightstage.launch as l; "
                            "print(c.__file__); print(*l.__path__)"],
                           cwd=tmp_path, env=clean_env(short_dir()), check=True, capture_output=True, text=True)
    for line in where.stdout.split():
        assert Path(line).resolve().is_relative_to(venv.resolve()), line


def test_installed_wheel_checks_and_runs_a_capture_from_another_folder(venv, tmp_path, short_dir):
    cli = str(venv / "bin" / "lightstage")
    check = subprocess.run([cli, "launch", "sim_capture", "--check"], cwd=tmp_path, env=clean_env(short_dir()),
                           capture_output=True, text=True, timeout=120)
    assert check.returncode == 0, check.stderr
    demo = subprocess.run([cli, "demo", "--resolution", "48", "--out", "maps", "--timeout", "240"],
                          cwd=tmp_path, env=clean_env(short_dir()), capture_output=True, text=True, timeout=300)
    assert demo.returncode == 0, demo.stderr[-3000:]
    # nothing compiled the kernel for this installation: the demo says it does, rather than wait silently
    assert "compiling the estimator's kernel" in demo.stderr, demo.stderr[-3000:]
    assert list((tmp_path / "maps").rglob("specular_albedo*")), sorted(p.name for p in (tmp_path / "maps").rglob("*"))
