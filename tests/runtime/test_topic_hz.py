"""`topic hz`'s statistics, apart from the graph: a burst's rate, then silence reported as silence."""

from lightstage.messages.wire import Meta
from lightstage.tools.verbs.topic import RateWindow


def meta(seq):
    return Meta(topic="frames", schema="Frame", version=1, seq=seq, publish_ns=0, source="cam0", pub_id=1, nbytes=100)


def test_a_burst_then_silence_is_not_its_old_average_forever():
    w = RateWindow(100)
    for i in range(11):
        w.add(meta(i), 10.0 + 0.1 * i)  # 10 Hz for one second
    first = w.report(11.0)
    assert abs(first["rate_hz"] - 10.0) < 1e-6 and not first.get("stale")
    later = w.report(15.0)  # nothing since: it used to print the 10 Hz again
    assert later["stale"] and "rate_hz" not in later
    assert abs(later["since_last_s"] - 4.0) < 1e-9
    w.add(meta(11), 15.5)
    assert not w.report(15.6).get("stale")


def test_gaps_in_sequence_numbers_are_drops():
    w = RateWindow(10)
    for seq in (0, 1, 4, 5):
        w.add(meta(seq), float(seq))
    assert w.report(6.0)["dropped_here"] == 2
