"""Launch files: strict parsing, substitutions, includes, overrides, errors with file:line."""

import textwrap

import pytest

from lightstage.tools.launch import LaunchError, build, load


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


BASIC = """\
args:
  count: {default: 5, type: int, help: frames to send}
  width: {default: 32, type: int}
nodes:
  - name: src
    type: synthetic_source
    params: {count: $(arg count), width: $(arg width)}
  - name: sink
    type: counting_sink
    namespace: rig1
    remap: {frames: /src/frames}
    params: {summary_path: "$(dirname)/summary.json"}
"""


def test_parse_args_substitution_and_namespaces(tmp_path):
    path = write(tmp_path, "g.yaml", BASIC.replace("/src/frames", "/frames"))
    desc = load(path)
    src, sink = desc.nodes
    assert src.params == {"count": 5, "width": 32}
    assert sink.fqname == "rig1/sink"
    assert sink.params["summary_path"] == f"{tmp_path.resolve()}/summary.json"
    g = build(desc)
    assert g.nodes["src"].pubs["frames"] == "frames"
    assert g.nodes["rig1/sink"].pubs["log"] == "rig1/sink/log"
    assert g.topics["frames"].subscribers == [("rig1/sink", "reliable")]


def test_overrides_args_and_node_params(tmp_path):
    path = write(tmp_path, "g.yaml", BASIC.replace("/src/frames", "/frames"))
    desc = load(path, ["count:=9", "rig1/sink.slow_s:=0.5", "src.dtype:=f4"])
    src, sink = desc.nodes
    assert src.params["count"] == 9 and src.params["dtype"] == "f4"
    assert sink.params["slow_s"] == 0.5


def test_include_with_args(tmp_path):
    write(tmp_path, "inner.yaml", """\
        args:
          n: {type: int}
        nodes:
          - name: src
            type: synthetic_source
            params: {count: $(arg n)}
        """)
    outer = write(tmp_path, "outer.yaml", """\
        args:
          total: {default: 7, type: int}
        include:
          - file: inner.yaml
            args: {n: $(arg total)}
        nodes:
          - name: sink
            type: counting_sink
            remap: {frames: /frames}
        """)
    desc = load(outer, ["total:=3"])
    assert [n.fqname for n in desc.nodes] == ["src", "sink"]
    assert desc.nodes[0].params["count"] == 3
    build(desc)


def problems_of(tmp_path, text, overrides=()):
    path = write(tmp_path, "bad.yaml", text)
    with pytest.raises(LaunchError) as info:
        build(load(path, list(overrides)))
    return info.value.problems, str(path.resolve())


def test_unknown_node_type_names_file_line_and_known_types(tmp_path):
    problems, path = problems_of(tmp_path, """\
        nodes:
          - name: a
            type: no_such_node
        """)
    assert problems[0].startswith(f"{path}:3: unknown node type 'no_such_node'")
    assert "synthetic_source" in problems[0]


def test_unknown_parameter(tmp_path):
    problems, path = problems_of(tmp_path, """\
        nodes:
          - name: src
            type: synthetic_source
            params:
              count: 3
              colour: red
        """)
    assert problems == [f"{path}:6: node 'src' (synthetic_source) has no parameter 'colour' "
                        f"(expected one of: {problems[0].split('expected one of: ')[1]}"]
    assert "width" in problems[0]


def test_bad_parameter_type_is_not_coerced(tmp_path):
    problems, path = problems_of(tmp_path, """\
        nodes:
          - name: src
            type: synthetic_source
            params: {count: "3"}
        """)
    assert problems == [f"{path}:4: node 'src': parameter 'count' expects int, got str '3'"]


def test_bad_choice_and_range(tmp_path):
    problems, _ = problems_of(tmp_path, """\
        nodes:
          - name: src
            type: synthetic_source
            params: {dtype: u7, width: 0}
        """)
    assert any("must be one of ['u1', 'u2', 'f4'], got 'u7'" in p for p in problems)
    assert any("'width' must be >= 1, got 0" in p for p in problems)


def test_dangling_topic(tmp_path):
    problems, path = problems_of(tmp_path, """\
        nodes:
          - name: sink
            type: counting_sink
            remap:
              frames: /nowhere
        """)
    assert problems[0].startswith(f"{path}:5: node 'sink' subscribes to 'nowhere' (port 'frames') "
                                  "but no node publishes it")


def test_unknown_keys_and_duplicates(tmp_path):
    problems, path = problems_of(tmp_path, """\
        nodez: []
        nodes:
          - name: a
            type: synthetic_source
            colour: red
          - name: a
            type: synthetic_source
        """)
    text = "\n".join(problems)
    assert f"{path}:1: unknown key 'nodez' in the launch file" in text
    assert f"{path}:5: unknown key 'colour' in node entry" in text
    assert f"{path}:6: duplicate node name 'a' (also at {path}:3)" in text


def test_schema_mismatch_between_ports(tmp_path):
    problems, _ = problems_of(tmp_path, """\
        nodes:
          - name: src
            type: synthetic_source
          - name: sink
            type: counting_sink
            remap: {frames: /src/log}
        """)
    assert "port 'frames' expects Frame, but 'src/log' carries Log" in problems[0]


def test_bad_overrides(tmp_path):
    path = write(tmp_path, "g.yaml", BASIC.replace("/src/frames", "/frames"))
    with pytest.raises(LaunchError, match="unknown argument 'nope'"):
        load(path, ["nope:=1"])
    with pytest.raises(LaunchError, match="no node named 'ghost'"):
        load(path, ["ghost.count:=1"])
    with pytest.raises(LaunchError, match="argument 'count' expects int, given value is str 'many'"):
        load(path, ["count:=many"])
    with pytest.raises(LaunchError, match="command line: node 'src': parameter 'count' expects int"):
        build(load(path, ["src.count:=1.5"]))
    with pytest.raises(LaunchError, match="expected name:=value"):
        load(path, ["count=3"])


def test_yaml_syntax_error_and_undeclared_arg(tmp_path):
    problems, path = problems_of(tmp_path, "nodes:\n  - name: [unclosed\n")
    assert problems[0].startswith(f"{path}:")
    assert "not valid YAML" in problems[0]
    problems, path = problems_of(tmp_path, "nodes:\n\t- name: a\n")  # libyaml does not name the character
    assert f"{path}:2: not valid YAML" in problems[0] and "(a tab: YAML indents with spaces)" in problems[0]
    problems, path = problems_of(tmp_path, """\
        nodes:
          - name: src
            type: synthetic_source
            params: {count: $(arg n)}
        """)
    assert f"{path}:4: $(arg n) refers to an undeclared argument" in problems[0]


def test_an_argument_whose_value_is_refused_is_reported_once_not_as_undeclared_at_each_use(tmp_path):
    """`resolution:=abc` for an int argument used twice: one problem, the refusal; its uses used to add
    "refers to an undeclared argument", of an argument the file does declare."""
    path = write(tmp_path, "g.yaml", """\
        args:
          width: {default: 32, type: int}
          mode: {default: a, type: str, choices: [a, b]}
        nodes:
          - name: src
            type: synthetic_source
            params: {width: $(arg width), height: $(arg width), pattern: $(arg mode)}
        """)
    for override, refusal in (("width:=abc", "argument 'width' expects int, given value is str 'abc'"),
                              ("mode:=c", "argument 'mode' must be one of ['a', 'b'], got 'c'")):
        with pytest.raises(LaunchError) as exc:
            load(path, [override])
        problems = str(exc.value)
        assert refusal in problems and "undeclared" not in problems, problems


def test_required_arg_and_include_cycle(tmp_path):
    problems, _ = problems_of(tmp_path, """\
        args:
          scene: {type: str}
        nodes: []
        """)
    assert "argument 'scene' is required (no default); pass scene:=VALUE" in problems[0]
    write(tmp_path, "a.yaml", "include: [{file: b.yaml}]\n")
    write(tmp_path, "b.yaml", "include: [{file: a.yaml}]\n")
    with pytest.raises(LaunchError, match="include cycle"):
        load(tmp_path / "a.yaml")


def test_delivery_mode_and_glob_subscription(tmp_path):
    path = write(tmp_path, "g.yaml", """\
        nodes:
          - name: src
            type: synthetic_source
          - name: sink
            type: counting_sink
            remap: {frames: "/fr*"}
            delivery: {frames: latest}
        """)
    g = build(load(path))
    assert g.nodes["sink"].subs["frames"] == (["frames"], "latest")
    problems, _ = problems_of(tmp_path, """\
        nodes:
          - name: src
            type: synthetic_source
          - name: sink
            type: counting_sink
            remap: {frames: /frames}
            delivery: {frames: sometimes}
        """)
    assert "delivery of port 'frames' must be 'reliable' or 'latest'" in problems[0]



def attached():
    from lightstage.tools.launch import AttachedGraph
    eps = {"reliable": "ipc:///nowhere/src.r", "lossy": "ipc:///nowhere/src.l"}
    return AttachedGraph("live1", "", {"frames": {"schema": "Frame", "publishers": {"src": eps}},
                                       "src/log": {"schema": "Log", "publishers": {"src": eps}}})


def test_a_graph_attached_to_a_running_one_subscribes_to_its_topics_midstream(tmp_path, run_dir):
    from lightstage.tools.launch import assign_endpoints
    path = write(tmp_path, "g.yaml", """\
        nodes:
          - name: sink
            type: counting_sink
            remap: {frames: /frames}
        """)
    g = assign_endpoints(build(load(path), attach=attached()))
    (sub,) = g.nodes["sink"].wiring.subscriptions
    assert sub.topics == ["frames"] and sub.publishers == {"src@live1": "ipc:///nowhere/src.r"}
    assert sub.midstream == ["src"]  # the source name its messages carry: no false drops before joining
    assert g.topics["frames"].publishers == ["src@live1"]
    # without the attached graph the same file has a dangling subscription
    with pytest.raises(LaunchError, match="no node publishes it"):
        build(load(path))


def test_an_attached_graph_topic_cannot_be_published_here_too(tmp_path):
    path = write(tmp_path, "g.yaml", """\
        nodes:
          - name: src2
            type: synthetic_source
            remap: {frames: /frames}
        """)
    with pytest.raises(LaunchError, match="publishes 'frames', which the attached graph live1 publishes already"):
        build(load(path), attach=attached())


def test_tcp_ports_for_nodes_are_free_distinct_and_below_the_ephemeral_range():
    """A port the kernel hands out for port 0 can become an outgoing connection's local port before the node
    binds it (CI: a joined host's node refused with EADDRINUSE, the graph never ready); ports below the
    ephemeral range are never handed to anyone who did not ask for them by number."""
    import socket

    from lightstage.tools.launch.graph import _ephemeral_low, free_tcp_port

    low = _ephemeral_low()
    ports = [free_tcp_port("127.0.0.1") for _ in range(200)]
    assert len(set(ports)) == len(ports) and all(1024 <= p < low for p in ports)
    for p in ports[:20]:  # and free: a node can bind each
        with socket.socket() as s:
            s.bind(("127.0.0.1", p))
