"""common.sync: stamp buffers and the two-stream pairing of colour and depth."""

import pytest

from common.sync import PairMatcher, StampBuffer


def test_the_buffer_is_bounded_and_finds_the_nearest_stamp() -> None:
    buffer: StampBuffer[str] = StampBuffer(capacity=3)
    for stamp in (10, 30, 20, 40):
        buffer.push(stamp, f"m{stamp}")
    assert len(buffer) == 3 and buffer.evicted == 1
    assert buffer.nearest(24, 5) == (20, "m20")
    assert buffer.nearest(26, 5) == (30, "m30")
    assert buffer.nearest(100, 5) is None
    assert buffer.drop_through(30) == 2 and buffer.newest() == (40, "m40")
    with pytest.raises(ValueError):
        StampBuffer(0)


def test_pairs_form_within_the_tolerance_in_either_order() -> None:
    matcher: PairMatcher[str] = PairMatcher(tolerance_ns=5)
    assert matcher.push(0, 100, "c100") is None
    pair = matcher.push(1, 103, "d103")
    assert pair is not None and (pair.stamp_ns, pair.first, pair.second, pair.skew_ns) == (
        100,
        "c100",
        "d103",
        3,
    )
    assert matcher.push(1, 200, "d200") is None
    pair = matcher.push(0, 198, "c198")
    assert pair is not None and (pair.first, pair.second, pair.skew_ns) == ("c198", "d200", 2)


def test_a_pair_discards_everything_older_in_both_streams() -> None:
    matcher: PairMatcher[str] = PairMatcher(tolerance_ns=2)
    for stamp in (10, 20, 30):
        matcher.push(0, stamp, f"c{stamp}")  # colour runs ahead; depth frames were lost
    pair = matcher.push(1, 30, "d30")
    assert pair is not None and pair.first == "c30"
    assert matcher.unpaired == 2  # c10 and c20 can never pair with a newer depth
    assert matcher.push(1, 20, "d20") is None  # a late, older depth frame finds nothing


def test_a_stream_that_stops_never_grows_memory() -> None:
    matcher: PairMatcher[int] = PairMatcher(tolerance_ns=0, capacity=4)
    for stamp in range(1000):
        assert matcher.push(0, stamp, stamp) is None
    assert len(matcher.buffers[0]) == 4 and matcher.unpaired == 996
    with pytest.raises(ValueError):
        matcher.push(2, 0, 0)


def test_a_restarted_stream_pairs_again_on_its_new_clock() -> None:
    matcher: PairMatcher[str] = PairMatcher(tolerance_ns=2)
    for stamp in (1000, 1010):
        matcher.push(0, stamp, f"c{stamp}")
    matcher.push(1, 1010, "d1010")
    matcher.push(0, 1020, "c1020")  # old clock, never paired
    matcher.restart(1, 5)  # depth starts over first
    assert matcher.push(1, 5, "d5") is None
    matcher.restart(0, 5)  # then colour: depth's new-clock frame must survive
    pair = matcher.push(0, 5, "c5")
    assert pair is not None and (pair.first, pair.second) == ("c5", "d5")
