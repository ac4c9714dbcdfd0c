"""Each node's package docstring says what it subscribes to and publishes: every port of its spec, by name."""

import importlib

import pytest

from lightstage.tools.launch import available_types, node_spec


@pytest.mark.parametrize("node_type", available_types())
def test_docstring_names_every_port_and_schema(node_type):
    doc = importlib.import_module(f"lightstage.nodes.{node_type}").__doc__
    spec = node_spec(node_type)
    assert "Subscribes" in doc or "subscribes" in doc
    assert "Publishes" in doc or "publishes" in doc
    for port, sub in spec.subscribes.items():
        assert f"``{port}``" in doc, f"{node_type}: subscription port {port!r} not documented"
        if sub.schema:
            assert sub.schema in doc, f"{node_type}: {sub.schema} not named"
    for port, pub in spec.publishes.items():
        assert f"``{port}``" in doc, f"{node_type}: publication port {port!r} not documented"
        assert pub.schema in doc, f"{node_type}: {pub.schema} not named"
