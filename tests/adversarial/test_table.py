"""The committed table of cases is the one the registry generates."""

from pathlib import Path

from tests.adversarial.table import render


def test_the_table_is_current():
    committed = (Path(__file__).parent / "README.md").read_text()
    assert committed == render(), "regenerate it: python -m tests.adversarial.table > tests/adversarial/README.md"
