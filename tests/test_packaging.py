"""Packaging metadata a build tool reads: a licence that is a licence file and an SPDX expression.

A TOML-table ``project.license`` made setuptools print its deprecation box three times on every install,
and the repository had no LICENSE file to back it.
"""

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_license_is_an_spdx_expression_backed_by_a_file():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert isinstance(project["project"]["license"], str) and project["project"]["license"] == "MIT"
    files = project["project"]["license-files"]
    assert files == ["LICENSE"] and "MIT License" in (ROOT / "LICENSE").read_text()
    # SPDX strings need setuptools 77 (PEP 639)
    assert any(r.replace(" ", "").startswith("setuptools>=77") for r in project["build-system"]["requires"])
