"""A running service under good and bad input, through a real router."""

import gc
import math
import os
import threading
import time

import msgpack
import msgspec
import pytest
import zenoh

from common import keys, schemas
from common.counters import RESTART_BACKWARDS_NS, Seen, StampGuard, StampRule
from common.service import Service
from common.session import ZenohSettings
from tests.conftest import alive_tokens, query_json, start_loadgen, wait_for
from tests.examples import examples

JOINT_KEY = "handover/gen3/joint_states"


def test_typed_messages_between_two_processes(router, client, spawn) -> None:
    got: list[tuple[str, str, bytes]] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            got.append((str(sample.key_expr), str(sample.encoding), sample.payload.to_bytes()))

    subscriber = client.declare_subscriber("handover/gen3/**", on_sample)
    proc = start_loadgen(
        spawn,
        router,
        duration=2,
        joint_rate=200,
        camera_rate=10,
        extra=("--width", "64", "--height", "48"),
    )
    assert proc.popen.wait(30) == 0, proc.output()
    time.sleep(0.3)
    subscriber.undeclare()
    joints = [(e, p) for k, e, p in got if k == JOINT_KEY]
    assert 300 <= len(joints) <= 420, len(joints)
    decoded = [schemas.decode(p, schemas.JointState) for _, p in joints]
    assert {e for e, _ in joints} == {"application/msgpack;handover.JointState/1"}
    seqs = [m.seq for m in decoded]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert all(m.robot == "gen3" for m in decoded)
    stamps = [m.stamp_ns for m in decoded]
    assert stamps == sorted(stamps)
    colours = [schemas.decode(p) for k, _, p in got if k == "handover/gen3/camera/color"]
    assert 15 <= len(colours) <= 25 and all(c.width == 64 for c in colours)


def _put(session: zenoh.Session, key: str, payload: bytes) -> None:
    session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)


def test_malformed_payloads_are_counted_and_the_service_stays_up(
    router, client, spawn, tmp_path
) -> None:
    proc = spawn("record", "--connect", router, "-o", str(tmp_path / "bad.mcap"))
    wait_for(lambda: alive_tokens(client, keys.RECORDER_ALIVE), 15)
    joint = examples()[0]
    body = msgpack.unpackb(schemas.encode(joint))

    def variant(**changes: object) -> bytes:
        return msgpack.packb({**body, **changes}, use_bin_type=True)

    bad = {
        "undecodable": b"\xc1" * 333,  # 0xc1 is never used in MessagePack
        "schema": schemas.encode(examples()[4]),  # a Tactile payload on joint_states
        "non-finite": variant(effort=[math.nan] * 7),
        "invalid": variant(position=[0.0] * 5),
        "too-large": os.urandom(10 * 1024 * 1024),
    }
    for payload in bad.values():
        _put(client, JOINT_KEY, payload)
    _put(client, JOINT_KEY, variant(stamp_ns=2_000, seq=1))
    _put(client, JOINT_KEY, variant(stamp_ns=1_000, seq=2))  # goes back in time
    # PROTOCOL.md refuses stamps that go back, not a repeat: neither of these is refused.
    _put(client, JOINT_KEY, variant(stamp_ns=2_000, seq=3))  # another message, one stamp
    _put(client, JOINT_KEY, variant(stamp_ns=2_000, seq=3))  # that message again

    def status() -> dict | None:
        reply = query_json(client, keys.RECORDER_STATUS)
        return reply if reply and reply["received"] >= 9 else None

    reply = wait_for(status, 20)
    assert reply["rejected"] == 6 and reply["repeated"] == 1
    assert reply["rejected_by_reason"] == {
        "undecodable": 1,
        "schema": 1,
        "non-finite": 1,
        "invalid": 1,
        "too-large": 1,
        "stamp": 1,
    }
    assert "goes back" in reply["last_error"]
    assert proc.alive()
    # Still serving: a good message is accepted and the status keeps answering.
    _put(client, JOINT_KEY, variant(stamp_ns=3_000, seq=4))
    wait_for(lambda: (query_json(client, keys.RECORDER_STATUS) or {}).get("received") == 10, 10)
    assert query_json(client, keys.RECORDER_STATUS)["rejected"] == 6
    assert "rejected on handover/gen3/joint_states (undecodable, 1 so far)" in proc.output()

    started = time.monotonic()
    assert proc.terminate(timeout=5) == 0
    assert time.monotonic() - started < 2.0
    wait_for(lambda: not alive_tokens(client, keys.RECORDER_ALIVE, timeout=0.5), 5)


def test_sigterm_stops_a_service_within_two_seconds(router, client, spawn) -> None:
    proc = start_loadgen(spawn, router, robot="arm-1", duration=60, joint_rate=500, camera_rate=0)
    wait_for(lambda: alive_tokens(client, "handover/arm-1/alive/loadgen"), 15)
    status = query_json(client, "handover/arm-1/status/loadgen")
    assert status["service"] == "loadgen" and status["version"]
    assert {"uptime_s", "received", "published", "rejected", "last_error"} <= status.keys()
    started = time.monotonic()
    assert proc.terminate(timeout=5) == 0
    assert time.monotonic() - started < 2.0
    assert not alive_tokens(client, "handover/arm-1/alive/loadgen", timeout=0.5)


def test_a_service_may_not_redefine_a_base_status_field() -> None:
    from common.service import Service
    from common.session import ZenohSettings

    class Clashing(Service):
        def status_extra(self) -> dict:
            return {"inputs": "wrench"}  # the base status's subscription list

    service = Clashing("clashing", ["gen3"], ZenohSettings())
    with pytest.raises(ValueError, match="may not redefine"):
        service.status()


def test_a_publish_after_the_service_closed_is_dropped_not_raised(router, client) -> None:
    """A device callback still running as the service closes (a camera frame from the
    driver's thread) publishes after its publisher is undeclared: it is dropped quietly, not
    ``zenoh.ZError: Undeclared publisher``, and not counted as published."""
    from common.service import Service
    from common.session import ZenohSettings

    class Bridge(Service):
        def setup(self) -> None:
            self.joints = self.publisher("gen3", "joint_states")

    got: list[bytes] = []
    subscriber = client.declare_subscriber(JOINT_KEY, lambda s: got.append(s.payload.to_bytes()))
    service = Bridge("robot_bridge", ["gen3"], ZenohSettings(connect=[router]))
    service.start()
    example = next(m for m in examples() if isinstance(m, schemas.JointState))
    fields = {
        name: getattr(example, name)
        for name in example.__struct_fields__
        if name not in ("robot", "seq", "stamp_ns")
    }
    fields["stamp_ns"] = time.time_ns()
    service.joints.publish(**fields)
    wait_for(lambda: len(got) == 1, 5)
    published = service.counters.published
    service.close()
    late = service.joints.publish(**fields)  # after close: no exception
    assert late.seq == 1 and service.counters.published == published
    time.sleep(0.3)
    assert len(got) == 1
    subscriber.undeclare()


def test_what_a_service_holds_once_set_up_is_frozen_out_of_the_garbage_collector(router) -> None:
    """A full collection walked every object alive (the classifier's torch and models: about
    100 ms on this machine); what setup made stays alive, so it is frozen and not walked."""
    from common.service import Service
    from common.session import ZenohSettings

    class Holding(Service):
        def setup(self) -> None:
            self.model = [[layer] for layer in range(10_000)]  # stands for a loaded network

    gc.unfreeze()
    service = Holding("holding", ["gen3"], ZenohSettings(connect=[router]))
    service.start()
    try:
        assert gc.get_freeze_count() >= 10_000
        assert all(tracked is not service.model for tracked in gc.get_objects())
        gc.collect()
        assert gc.get_freeze_count() >= 10_000  # a collection leaves them frozen
    finally:
        service.close()
        gc.unfreeze()


def test_a_service_of_several_robots_takes_each_topic_on_one_subscription(router, client) -> None:
    """Several robots: one subscription per topic (``handover/*/joint_states``) on a
    session of its own, taken on one thread, each robot's messages to its own handler, a
    robot not served dropped by its key and counted as ``foreign``, and a payload on a
    served robot's key still validated; one robot: its own key, on the service's session."""
    from common.service import Service
    from common.session import ZenohSettings

    got: dict[str, list[int]] = {"r1": [], "r2": []}
    threads: set[str] = set()

    def take(robot: str, message: schemas.Message) -> None:
        threads.add(threading.current_thread().name)
        got[robot].append(message.seq)

    class Two(Service):
        def setup(self) -> None:
            self.subscribe_topic(
                "joint_states",
                {robot: (lambda key, message, r=robot: take(r, message)) for robot in got},
            )

    class One(Service):
        def setup(self) -> None:
            self.subscribe_topic("joint_states", {"r1": lambda key, message: None})

    two = Two("two", ["r1", "r2"], ZenohSettings(connect=[router]))
    one = One("one", ["r1"], ZenohSettings(connect=[router]))
    two.start()
    one.start()
    try:
        assert two.inputs == ["handover/*/joint_states"]
        assert one.inputs == ["handover/r1/joint_states"]
        # Several robots: the input on a session of its own, taken on the drain's thread.
        assert two.data_session is not two.session and one.data_session is one.session
        example = next(m for m in examples() if isinstance(m, schemas.JointState))
        time.sleep(0.5)  # the subscriptions reach the router
        for seq, robot in enumerate(["r1", "r2", "r3", "r1", "r2"]):
            message = schemas.JointState(
                **{
                    **{n: getattr(example, n) for n in example.__struct_fields__},
                    "robot": robot,
                    "seq": seq,
                    "stamp_ns": time.time_ns(),
                }
            )
            _put(client, keys.topic_key(robot, "joint_states"), schemas.encode(message))
        _put(client, keys.topic_key("r2", "joint_states"), b"\x01not msgpack")
        wait_for(lambda: len(got["r1"]) + len(got["r2"]) == 4 and two.counters.rejected == 1, 5)
        assert got == {"r1": [0, 3], "r2": [1, 4]} and threads == {"two-drain"}
        assert two.counters.foreign == 1 and two.counters.received == 5
        assert query_json(client, keys.status_key("r1", "two"))["foreign"] == 1
    finally:
        two.close()
        one.close()


def test_a_stamp_that_goes_back_is_refused_and_one_that_repeats_is_told_apart() -> None:
    guard = StampGuard()
    key = "handover/gen3/joint_states"
    assert guard.check(key, 2_000, 1) is Seen.NEW
    assert guard.check(key, 2_000, 2) is Seen.SAME  # another message on one stamp
    assert guard.check(key, 2_000, 2) is Seen.DUPLICATE  # that message again
    assert guard.check(key, 1_999, 3) is Seen.BACK
    assert guard.why_back(key, 1_999) == "stamp 1999 goes back from 2000"
    assert guard.check(key, 2_001, 3) is Seen.NEW
    assert guard.check("handover/gen3b/joint_states", 5, 0) is Seen.NEW  # keys apart
    # A sample numbered 0 far back is a publisher that restarted, where the caller allows it.
    far_back = 2_001 - RESTART_BACKWARDS_NS - 1
    assert guard.check(key, far_back, 0) is Seen.BACK
    assert guard.check(key, far_back, 0, restarts=True) is Seen.RESTARTED
    assert guard.check(key, far_back + 1, 1) is Seen.NEW
    assert guard.check(key, far_back - 5, 0, restarts=True) is Seen.BACK  # 0, not far back


def test_a_subscription_takes_a_repeated_stamp_as_its_stamp_rule_says() -> None:
    service = Service("probe", ["gen3"], ZenohSettings())  # accept() needs no session
    key = "handover/gen3/joint_states"
    message = examples()[0]
    again = schemas.encode(msgspec.structs.replace(message, seq=message.seq + 1))
    payload = schemas.encode(message)
    events = [service.accept(key, p, stamp_rule=StampRule.EVENTS) for p in (payload, again)]
    assert all(m is not None for m in events)
    assert service.accept(key, again, stamp_rule=StampRule.EVENTS) is None  # a duplicate
    other = "handover/gen3/wrench"
    wrench = next(m for m in examples() if isinstance(m, schemas.Wrench))
    taken = [
        service.accept(
            other,
            schemas.encode(msgspec.structs.replace(wrench, seq=n)),
            stamp_rule=StampRule.SAMPLES,
        )
        for n in (1, 2)
    ]
    assert taken[0] is not None and taken[1] is None  # one sample per instant
    assert service.counters.snapshot()["repeated"] == 2
    assert service.counters.snapshot()["rejected"] == 0
