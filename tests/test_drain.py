"""SampleDrain: several subscriptions taken on one thread, through a real router."""

import logging
import threading
import time

import pytest
import zenoh

from common.drain import (
    BACKLOG_WAIT_S,
    BATCH,
    IDLE_MAX_S,
    IDLE_S,
    QUIET_S,
    Backlog,
    IdleWait,
    SampleDrain,
)
from common.session import ZenohSettings, open_session
from tests.conftest import wait_for

LOG = logging.getLogger("test-drain")


def _put(session: zenoh.Session, key: str, payload: bytes) -> None:
    session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)


def _drain_session(router: str) -> zenoh.Session:
    return open_session(ZenohSettings(connect=[router], connect_timeout_s=10))


def test_one_thread_takes_every_subscription_each_in_its_own_order(router, client) -> None:
    session = _drain_session(router)
    got: dict[str, list[int]] = {"a": [], "b": []}
    threads: set[str] = set()
    errors: list[str] = []

    def taker(topic: str):
        def deliver(sample: zenoh.Sample) -> None:
            threads.add(threading.current_thread().name)
            got[topic].append(int(sample.payload.to_bytes()))

        return deliver

    drain = SampleDrain(session, "test", LOG, errors.append)
    drain.subscribe("drain/a", taker("a"))
    drain.subscribe("drain/b", taker("b"))
    drain.start()
    try:
        time.sleep(0.5)  # the subscriptions reach the router
        for k in range(300):
            _put(client, "drain/a", str(k).encode())
            _put(client, "drain/b", str(k).encode())
        wait_for(lambda: len(got["a"]) == len(got["b"]) == 300, 10)
        assert got == {"a": list(range(300)), "b": list(range(300))}
        assert threads == {"test-drain"} and errors == []
    finally:
        drain.undeclare()
        session.close()


def test_a_delivery_that_raises_is_noted_and_the_samples_after_it_still_come(
    router, client
) -> None:
    session = _drain_session(router)
    got: list[bytes] = []
    errors: list[str] = []

    def deliver(sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        if payload == b"bad":
            raise ValueError("a handler's bug")
        got.append(payload)

    drain = SampleDrain(session, "test", LOG, errors.append)
    drain.subscribe("drain/c", deliver)
    drain.start()
    try:
        time.sleep(0.5)
        for payload in (b"1", b"bad", b"2"):
            _put(client, "drain/c", payload)
        wait_for(lambda: len(got) == 2, 10)
        assert got == [b"1", b"2"]
        assert len(errors) == 1 and "drain/c: delivery failed: ValueError" in errors[0]
    finally:
        drain.undeclare()
        session.close()


def test_undeclare_returns_only_once_the_delivery_under_way_has_ended(router, client) -> None:
    """What lets a service undeclare its publishers after its input: nothing delivered
    after ``undeclare()`` returns."""
    session = _drain_session(router)
    started, ended = threading.Event(), threading.Event()
    delivered: list[float] = []

    def deliver(sample: zenoh.Sample) -> None:
        started.set()
        time.sleep(0.3)
        delivered.append(time.monotonic())
        ended.set()

    drain = SampleDrain(session, "test", LOG, lambda text: None)
    drain.subscribe("drain/d", deliver)
    drain.start()
    try:
        time.sleep(0.5)
        for _ in range(5):
            _put(client, "drain/d", b"x")
        assert started.wait(10)
        drain.undeclare()
        returned = time.monotonic()
        assert ended.is_set() and delivered[-1] <= returned
        count = len(delivered)
        time.sleep(0.5)
        assert len(delivered) == count < 5
    finally:
        drain.undeclare()
        session.close()


def test_a_drain_takes_no_subscription_once_started(router) -> None:
    session = _drain_session(router)
    drain = SampleDrain(session, "test", LOG, lambda text: None)
    drain.subscribe("drain/e", lambda sample: None)
    drain.start()
    try:
        with pytest.raises(RuntimeError, match="before the drain starts"):
            drain.subscribe("drain/f", lambda sample: None)
    finally:
        drain.undeclare()
        session.close()


def test_an_urgent_subscription_is_taken_whole_in_its_turn_not_behind_a_busy_one(
    router, client
) -> None:
    """What a decision waits on (fusion's triggers and frames) does not queue behind the
    joint states: a busy topic gets BATCH samples a turn, an urgent one its whole queue."""
    session = _drain_session(router)
    order: list[str] = []
    drain = SampleDrain(session, "test", LOG, lambda text: None)
    drain.subscribe("drain/busy", lambda sample: order.append("busy"))
    drain.subscribe("drain/urgent", lambda sample: order.append("urgent"), urgent=True)
    try:
        time.sleep(0.5)
        for _ in range(100):
            _put(client, "drain/busy", b"x")
        for _ in range(40):
            _put(client, "drain/urgent", b"x")
        time.sleep(1.0)  # all queued in the drain's channels before it starts
        drain.start()
        wait_for(lambda: len(order) == 140, 10)
        assert order[:BATCH] == ["busy"] * BATCH
        assert order[BATCH : BATCH + 40] == ["urgent"] * 40
        assert order[BATCH + 40 :] == ["busy"] * (100 - BATCH)
    finally:
        drain.undeclare()
        session.close()


def test_an_idle_drain_looks_often_while_its_inputs_are_live_and_backs_off_once_quiet() -> None:
    idle = IdleWait()
    assert idle.after(True, 10.0) is None  # a turn that delivered: the next one at once
    # Gaps shorter than QUIET_S, as between a 40 Hz stream's samples: every IDLE_S.
    now = 10.0
    while now < 10.0 + 0.9 * QUIET_S:
        assert idle.after(False, now) == IDLE_S
        now += IDLE_S
    # Quiet for QUIET_S: twice as long each time, up to IDLE_MAX_S.
    now = 10.0 + QUIET_S
    waits = [idle.after(False, now + k * IDLE_MAX_S) for k in range(6)]
    assert waits[0] == IDLE_S and waits[1] == 2 * IDLE_S and waits[-1] == IDLE_MAX_S
    assert waits == sorted(waits)
    # A sample again: back to IDLE_S at once.
    assert idle.after(True, now + 1.0) is None
    assert idle.after(False, now + 1.0 + IDLE_S) == IDLE_S


def test_a_drain_that_never_saw_a_sample_backs_off_from_the_start() -> None:
    idle = IdleWait()
    assert [idle.after(False, 0.0) for _ in range(4)] == [
        IDLE_S, min(2 * IDLE_S, IDLE_MAX_S), min(4 * IDLE_S, IDLE_MAX_S), IDLE_MAX_S
    ]  # fmt: skip


def _backlog(first: set[str]) -> Backlog[tuple[str, int]]:
    return Backlog(lambda item: item[0], lambda source: source in first)


def test_a_backlog_delivers_the_sources_named_first_before_the_others_each_in_order() -> None:
    backlog = _backlog({"acting"})
    for k in range(3):
        for j, source in enumerate(("rest-1", "acting", "rest-2")):
            backlog.add((source, k), (3 * k + j) * 1e-4)
    delivered = [backlog.next(0.001) for _ in range(len(backlog))]
    assert delivered == [("acting", 0), ("acting", 1), ("acting", 2)] + [
        (source, k) for k in range(3) for source in ("rest-1", "rest-2")
    ]
    assert backlog.next(0.001) is None and len(backlog) == 0
    # Each of the acting source's items went ahead of one that came before it.
    assert backlog.served_first == 3


def test_a_source_keeps_its_queue_while_any_of_its_items_wait_so_its_order_holds() -> None:
    """A robot whose window opens while its joint states wait among the others' must not
    have its newer ones delivered before those."""
    first: set[str] = set()
    backlog = _backlog(first)
    backlog.add(("robot", 0), 0.0)
    first.add("robot")  # its estimate is due now, with item 0 still waiting
    backlog.add(("robot", 1), 0.0)
    backlog.add(("other", 0), 0.0)
    assert [backlog.next(0.0) for _ in range(3)] == [("robot", 0), ("robot", 1), ("other", 0)]
    # Once none of its items waits, it is placed afresh.
    backlog.add(("other", 1), 0.0)
    backlog.add(("robot", 2), 0.0)
    assert [backlog.next(0.0) for _ in range(2)] == [("robot", 2), ("other", 1)]


def test_an_item_not_named_first_waits_no_longer_than_the_backlogs_bound() -> None:
    backlog = _backlog({"acting"})
    backlog.add(("rest", 0), 0.0)
    for k in range(100):
        backlog.add(("acting", k), 0.0)
    assert backlog.next(0.5 * BACKLOG_WAIT_S) == ("acting", 0)
    assert backlog.next(BACKLOG_WAIT_S) == ("rest", 0)
    assert backlog.next(BACKLOG_WAIT_S) == ("acting", 1)


def test_a_drain_with_a_backlog_takes_a_sources_samples_first_through_a_real_router(
    router, client
) -> None:
    session = _drain_session(router)
    order: list[tuple[str, int]] = []

    def deliver(sample: zenoh.Sample) -> None:
        order.append((str(sample.key_expr).split("/")[1], int(sample.payload.to_bytes())))

    drain = SampleDrain(session, "test", LOG, lambda text: None)
    source = (lambda sample: str(sample.key_expr).split("/")[1], lambda robot: robot == "r7")
    drain.subscribe("drain/*/joints", deliver, first=source)
    try:
        time.sleep(0.5)
        for k in range(20):
            for robot in ("r1", "r2", "r7", "r3"):
                _put(client, f"drain/{robot}/joints", str(k).encode())
        time.sleep(1.0)  # all queued in the drain's channel before it starts
        drain.start()
        wait_for(lambda: len(order) == 80, 10)
        assert order[:20] == [("r7", k) for k in range(20)]
        for robot in ("r1", "r2", "r3", "r7"):
            assert [k for r, k in order if r == robot] == list(range(20))
        assert drain.served_first == 20
    finally:
        drain.undeclare()
        session.close()


def test_a_backlog_whose_ordering_raises_still_delivers_every_item_and_says_why() -> None:
    errors: list[str] = []

    def source(item: tuple[str, int]) -> str:
        if item[0] == "no-key":
            raise ValueError("a key with no robot")
        return item[0]

    def first(source: str) -> bool:
        if source == "broken":
            raise KeyError(source)
        return source == "acting"

    backlog: Backlog[tuple[str, int]] = Backlog(source, first, on_error=errors.append)
    for k in range(2):
        for name in ("broken", "no-key", "acting"):
            backlog.add((name, k), 0.0)
    assert [backlog.next(0.0) for _ in range(6)] == [
        ("acting", 0), ("acting", 1), ("broken", 0), ("no-key", 0), ("broken", 1), ("no-key", 1)
    ]  # fmt: skip
    # "broken" is asked once, while none of its items waits; each "no-key" item fails.
    assert errors == [
        "ordering failed: KeyError('broken')",
        "ordering failed: ValueError('a key with no robot')",
        "ordering failed: ValueError('a key with no robot')",
    ]
    assert len(backlog) == 0


def test_a_drain_whose_ordering_raises_delivers_every_sample_and_logs_once(
    router, client, caplog
) -> None:
    session = _drain_session(router)
    got: list[int] = []
    errors: list[str] = []

    def broken(robot: str) -> bool:
        raise RuntimeError("a bug in first")

    drain = SampleDrain(session, "test", LOG, errors.append)
    order = (lambda sample: str(sample.key_expr).split("/")[1], broken)
    drain.subscribe(
        "drain/*/ordered", lambda sample: got.append(int(sample.payload.to_bytes())), first=order
    )
    drain.start()
    try:
        time.sleep(0.5)
        with caplog.at_level(logging.ERROR, logger=LOG.name):
            for k in range(5):
                _put(client, f"drain/r{k % 2}/ordered", str(k).encode())
            wait_for(lambda: len(got) == 5, 10)
        assert got == list(range(5))
        assert len(errors) == drain.ordering_failures >= 1
        assert all("ordering failed: RuntimeError('a bug in first')" in e for e in errors)
        logged = [r for r in caplog.records if "could not order" in r.getMessage()]
        assert len(logged) == 1
    finally:
        drain.undeclare()
        session.close()
