"""The device clock mapped onto the host's (common/clockmap.py): the fastest sample sets the
offset, and with a span, only samples of the last span count, so a device clock that stalls
and catches up (a simulated world's on a loaded host) is followed at once."""

import threading

import pytest

from common.clockmap import ClockMap

MS = 1_000_000
HOST = 10**15


def test_the_fastest_of_the_last_window_samples_sets_the_offset() -> None:
    clock = ClockMap(window=3)
    for device, delay in ((0, 2), (10, 5), (20, 7)):
        clock.stamp(device * MS, HOST + (device + delay) * MS)
    assert clock.offset_ns() == HOST + 2 * MS
    clock.stamp(30 * MS, HOST + 36 * MS)  # the 2 ms sample leaves the window of three
    assert clock.offset_ns() == HOST + 5 * MS


def test_without_a_span_a_stall_holds_the_offset_of_the_samples_before_it() -> None:
    clock = ClockMap(window=50)
    for tick in range(50):  # a 100 Hz stream 1 ms behind the host
        clock.stamp(tick * 10 * MS, HOST + (tick * 10 + 1) * MS)
    # The device's clock stops for 600 ms while the host's goes on, then it resumes.
    clock.stamp(500 * MS, HOST + 1101 * MS)
    assert clock.offset_ns() == HOST + 1 * MS  # a frame received now would be put 600 ms ahead


def test_with_a_span_a_stalled_clock_is_followed_by_its_first_sample_after_the_stall() -> None:
    clock = ClockMap(window=50, span_ns=100 * MS)
    for tick in range(50):
        clock.stamp(tick * 10 * MS, HOST + (tick * 10 + 1) * MS)
    assert clock.stamp(500 * MS, HOST + 1101 * MS) == HOST + 1101 * MS
    assert clock.offset_ns() == HOST + 601 * MS
    # As it catches up, its faster samples within the span set the offset again.
    clock.stamp(510 * MS, HOST + 1105 * MS)
    assert clock.offset_ns() == HOST + 595 * MS


def test_within_the_span_the_jitter_of_the_transport_is_still_shed() -> None:
    clock = ClockMap(window=50, span_ns=100 * MS)
    delays = [3, 1, 4, 1, 5, 9, 2, 6]
    for tick, delay in enumerate(delays):
        clock.stamp(tick * 10 * MS, HOST + (tick * 10 + delay) * MS)
    assert clock.offset_ns() == HOST + 1 * MS


def test_reset_forgets_every_sample() -> None:
    clock = ClockMap(span_ns=100 * MS)
    clock.stamp(0, HOST)
    clock.reset()
    assert clock.offset_ns() is None


@pytest.mark.parametrize(("window", "span_ns"), [(0, None), (5, -1)])
def test_a_window_below_one_or_a_negative_span_is_refused(window: int, span_ns: int | None) -> None:
    with pytest.raises(ValueError, match="window"):
        ClockMap(window=window, span_ns=span_ns)


def test_samples_and_readings_on_two_threads_never_meet_a_half_changed_window() -> None:
    """The bridge stamps the arm's samples on one thread and reads the offset for each camera
    frame on another (at 4f16678 the camera's thread died of 'deque mutated during
    iteration' on the first try in the emulated hardware profile)."""
    clock = ClockMap(window=50, span_ns=100 * MS)
    stop, failures = threading.Event(), []

    def read() -> None:
        while not stop.is_set():
            try:
                clock.offset_ns()
            except RuntimeError as error:
                failures.append(error)
                return

    reader = threading.Thread(target=read)
    reader.start()
    try:
        for tick in range(200_000):
            clock.stamp(tick * MS, HOST + (tick + tick % 7) * MS)
    finally:
        stop.set()
        reader.join()
    assert failures == []
