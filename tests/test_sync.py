"""common.sync: stamp buffers, colour–depth pairing, the N-stream approximate-time sync."""

import random

import pytest

from common.sync import ApproximateTimeSynchronizer, PairMatcher, StampBuffer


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


def test_frames_sent_on_the_new_clock_before_the_other_stream_restarts_survive() -> None:
    matcher: PairMatcher[str] = PairMatcher(tolerance_ns=2)
    for stamp in (1000, 1010):
        matcher.push(0, stamp, f"c{stamp}")
        matcher.push(1, stamp, f"d{stamp}")
    matcher.restart(0, 5)  # colour starts over and sends two frames before depth's first
    assert matcher.push(0, 5, "c5") is None and matcher.push(0, 15, "c15") is None
    matcher.restart(1, 5)
    first = matcher.push(1, 5, "d5")
    second = matcher.push(1, 15, "d15")
    assert first is not None and (first.first, first.second) == ("c5", "d5")
    assert second is not None and (second.first, second.second) == ("c15", "d15")


# ---- ApproximateTimeSynchronizer (message_filters semantics) -------------------------------
MS = 1_000_000


def _jittered(period_ms: float, count: int, jitter_ms: float, seed: int, start_ms: float = 0.0):
    rng = random.Random(seed)
    return [
        round((start_ms + i * period_ms + rng.uniform(-jitter_ms, jitter_ms)) * MS)
        for i in range(count)
    ]


def test_every_set_lies_within_the_slop_and_uses_each_message_once() -> None:
    # 40 Hz, 30 Hz and 25 Hz streams with ±4 ms jitter; each message is delayed by 0–60 ms,
    # so streams interleave out of stamp order (a slow detector, a fast arm).
    streams = [_jittered(25, 120, 4, 1), _jittered(33.3, 90, 4, 2), _jittered(40, 75, 4, 3)]
    rng = random.Random(4)
    arrivals = sorted(
        ((stamp + rng.randrange(60 * MS), s, stamp) for s, ss in enumerate(streams) for stamp in ss)
    )
    arrivals = [(s, stamp) for _, s, stamp in arrivals]
    assert arrivals != sorted(arrivals, key=lambda a: a[1])
    sync: ApproximateTimeSynchronizer[tuple[int, int]] = ApproximateTimeSynchronizer(
        3, queue_size=200, slop_ns=10 * MS
    )
    sets = [out for s, t in arrivals if (out := sync.push(s, t, (s, t))) is not None]
    in_order: ApproximateTimeSynchronizer[tuple[int, int]] = ApproximateTimeSynchronizer(
        3, queue_size=200, slop_ns=10 * MS
    )
    by_stamp = sorted(arrivals, key=lambda a: a[1])
    expected = [out for s, t in by_stamp if (out := in_order.push(s, t, (s, t))) is not None]
    assert len(expected) >= 20  # the instants where all three streams come within 10 ms
    assert sorted(x.stamps for x in sets) == sorted(x.stamps for x in expected)
    used: set[tuple[int, int]] = set()
    for synced in sets:
        assert synced.spread_ns <= 10 * MS
        assert [item[0] for item in synced.items] == [0, 1, 2]
        assert [item[1] for item in synced.items] == list(synced.stamps)
        assert not used & set(synced.items)
        used |= set(synced.items)


def test_in_order_delivery_pairs_each_message_with_its_nearest_partner() -> None:
    sync: ApproximateTimeSynchronizer[str] = ApproximateTimeSynchronizer(2, 10, 20 * MS)
    assert sync.push(0, 100 * MS, "a100") is None
    assert sync.push(1, 60 * MS, "b60") is None  # 40 ms away: beyond the slop
    synced = sync.push(1, 110 * MS, "b110")
    assert synced is not None and synced.items == ("a100", "b110") and synced.spread_ns == 10 * MS
    # Firing dropped b60 (older than the b110 used): it can never be in a later set.
    assert sync.pending(1) == [] and sync.dropped == 1


def test_the_candidate_nearest_the_new_message_wins() -> None:
    sync: ApproximateTimeSynchronizer[str] = ApproximateTimeSynchronizer(2, 10, 50 * MS)
    for stamp in (70, 95, 120):
        sync.push(1, stamp * MS, f"b{stamp}")
    synced = sync.push(0, 100 * MS, "a100")
    assert synced is not None and synced.items == ("a100", "b95")
    assert sync.pending(1) == [(120 * MS, "b120")]  # newer than the one used: it stays


def test_a_late_message_still_pairs_by_stamp_not_arrival() -> None:
    sync: ApproximateTimeSynchronizer[str] = ApproximateTimeSynchronizer(2, 10, 15 * MS)
    sync.push(0, 200 * MS, "a200")
    sync.push(0, 100 * MS, "a100")  # arrives late, out of order
    synced = sync.push(1, 105 * MS, "b105")
    assert synced is not None and synced.items == ("a100", "b105")
    assert sync.pending(0) == [(200 * MS, "a200")]


def test_a_missing_stream_never_fires_and_memory_stays_bounded() -> None:
    sync: ApproximateTimeSynchronizer[int] = ApproximateTimeSynchronizer(3, 5, 10 * MS)
    for i in range(1000):
        assert sync.push(0, i * 25 * MS, i) is None
        assert sync.push(1, i * 25 * MS + MS, i) is None  # stream 2 never sends
    assert len(sync.pending(0)) == 5 and len(sync.pending(1)) == 5
    assert sync.dropped == 2 * 995 and sync.synced == 0


def test_a_message_older_than_a_full_queue_is_dropped_at_once() -> None:
    sync: ApproximateTimeSynchronizer[int] = ApproximateTimeSynchronizer(2, 2, 5 * MS)
    sync.push(0, 50 * MS, 1)
    sync.push(0, 60 * MS, 2)
    assert sync.push(0, 10 * MS, 3) is None and sync.dropped == 1
    assert [stamp for stamp, _ in sync.pending(0)] == [50 * MS, 60 * MS]


def test_discard_and_validation() -> None:
    sync: ApproximateTimeSynchronizer[int] = ApproximateTimeSynchronizer(2, 4, 0)
    sync.push(0, 5, 1)
    assert sync.discard(0, 5) and not sync.discard(0, 5)
    assert sync.push(1, 5, 2) is None  # zero slop: only equal stamps pair
    synced = sync.push(0, 5, 3)
    assert synced is not None and synced.spread_ns == 0
    for bad in ((1, 4, 0), (2, 0, 0), (2, 4, -1)):
        with pytest.raises(ValueError):
            ApproximateTimeSynchronizer(*bad)
    with pytest.raises(ValueError):
        sync.push(2, 0, 0)
