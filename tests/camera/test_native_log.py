"""Native libraries' own output lines (fds 1 and 2) become log records (nodes/camera/native_log.py)."""

import os

from lightstage.nodes.camera.native_log import native_output, parse_native_line


def test_spdlog_lines_keep_their_level_and_source():
    assert parse_native_line("[2026-12-15 14:27:39.162] [depthai] [warning] USB protocol not available",
                             "depthai") == ("warning", "depthai", "USB protocol not available")
    assert parse_native_line("[t] [host] [critical] boom", "x") == ("error", "host", "boom")
    assert parse_native_line("[t] [depthai] [trace] hello", "x")[0] == "debug"
    assert parse_native_line("Pylon: no camera", "pylon") == ("warning", "pylon", "Pylon: no camera")


def test_what_a_library_writes_on_the_descriptors_is_captured_not_printed(capfd):
    heard = []
    with native_output(lambda *a: heard.append(a), "depthai"):
        os.write(1, b"[t] [depthai] [info] searching\n")
        os.write(2, b"[t] [depthai] [error] no device\n\n")
    assert heard == [("info", "depthai", "searching"), ("error", "depthai", "no device")]
    out, err = capfd.readouterr()
    assert "searching" not in out and "no device" not in err
    os.write(2, b"after\n")  # the descriptors are back
    assert "after" in capfd.readouterr().err
