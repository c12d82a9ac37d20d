"""robot_bridge: the Kortex mapping with recorded values, rates, streams, backends."""

import math
import threading
import time

import numpy as np
import pytest
import zenoh

from common import schemas
from services.robot_bridge.feedback import (
    FeedbackError,
    RateLimiter,
    joint_state_fields,
    wrap,
)
from tests.conftest import alive_tokens, query_json, wait_for

# BaseCyclic feedback as a Gen3 reports it at Kinova's Home pose (degrees in [0, 360)).
RECORDED_ACTUATORS = [
    {"position": 359.98, "velocity": 0.01, "torque": 0.12},
    {"position": 15.02, "velocity": -0.02, "torque": -20.7},
    {"position": 180.01, "velocity": 0.0, "torque": -0.2},
    {"position": 230.0, "velocity": 0.03, "torque": 14.1},
    {"position": 0.04, "velocity": 0.0, "torque": 0.01},
    {"position": 54.97, "velocity": -0.01, "torque": 6.5},
    {"position": 90.0, "velocity": 0.0, "torque": 0.0},
]


class ActuatorFeedback:
    """Shaped like kortex_api's protobuf ActuatorFeedback (attributes, not keys)."""

    def __init__(self, position: float, velocity: float, torque: float) -> None:
        self.position, self.velocity, self.torque = position, velocity, torque


def test_recorded_kortex_feedback_maps_to_a_joint_state() -> None:
    for actuators in (RECORDED_ACTUATORS, [ActuatorFeedback(**a) for a in RECORDED_ACTUATORS]):
        fields = joint_state_fields(actuators)
        assert fields["name"] == list(schemas.JOINT_NAMES)
        expected = np.radians([-0.02, 15.02, 180.01 - 360, -130.0, 0.04, 54.97, 90.0])
        assert np.allclose(fields["position"], expected, atol=1e-9)
        assert np.allclose(fields["velocity"], np.radians([0.01, -0.02, 0, 0.03, 0, -0.01, 0]))
        assert fields["effort"] == [a["torque"] for a in RECORDED_ACTUATORS]
        schemas.JointState(stamp_ns=1, seq=0, robot="gen3", **fields)


@pytest.mark.parametrize(
    "actuators",
    [
        RECORDED_ACTUATORS[:6],
        [*RECORDED_ACTUATORS[:6], {"position": math.nan, "velocity": 0, "torque": 0}],
        [*RECORDED_ACTUATORS[:6], {"position": 1.0, "velocity": 0}],
        [*RECORDED_ACTUATORS[:6], {"position": True, "velocity": 0, "torque": 0}],
    ],
)
def test_bad_feedback_is_refused(actuators: list) -> None:
    with pytest.raises(FeedbackError):
        joint_state_fields(actuators)


def test_wrap() -> None:
    assert wrap(math.pi) == math.pi and wrap(-math.pi) == math.pi
    assert wrap(math.radians(230)) == pytest.approx(math.radians(-130))


@pytest.mark.parametrize("rate", [40.0, 100.0, 333.0, 1000.0])
def test_rate_limiter_decimates_a_1khz_source_exactly(rate: float) -> None:
    limiter = RateLimiter(rate)
    rng = np.random.default_rng(0)
    stamps = (np.arange(10_000) * 1e6 + rng.normal(0, 5e4, 10_000)).astype(int)  # 50 µs jitter
    admitted = sum(limiter.admit(int(s)) for s in stamps)
    assert admitted == pytest.approx(rate * 10, rel=0.01)


def _streams(client: zenoh.Session, robot: str = "gen3"):
    got: dict[str, list] = {}
    arrivals: dict[str, list[int]] = {}
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        topic = str(sample.key_expr).split("/", 2)[2]
        message = schemas.decode(sample.payload.to_bytes())  # every message validates
        with lock:
            got.setdefault(topic, []).append(message)
            arrivals.setdefault(topic, []).append(time.time_ns())

    return got, arrivals, client.declare_subscriber(f"handover/{robot}/**", on_sample)


def _rate(messages: list) -> float:
    stamps = [m.stamp_ns for m in messages]
    return (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e9)


@pytest.mark.parametrize("rate", [40, 1000])
def test_bridge_streams_validate_at_their_configured_rates(router, client, spawn, rate) -> None:
    spawn("world", "--connect", router)
    spawn("robot_bridge", "--connect", router, "--rate", str(rate))
    wait_for(lambda: alive_tokens(client, "handover/gen3/alive/robot_bridge"), 20)
    time.sleep(1.0)
    got, arrivals, subscriber = _streams(client)
    polls: list[tuple[int, int]] = []  # (our clock as the query left, the world's clock)
    polling = threading.Event()

    def poll_world_clock() -> None:
        while not polling.wait(0.1):
            sent = time.time_ns()
            result = query_json(client, "handover/gen3/sim/result")
            if result is not None:
                polls.append((sent, result["now_ns"]))

    poller = threading.Thread(target=poll_world_clock, daemon=True)
    poller.start()
    time.sleep(4.0)
    polling.set()
    poller.join(5)
    subscriber.undeclare()
    assert len(polls) >= 10, polls
    world_s = (polls[-1][1] - polls[0][1]) / 1e9  # below the wall's time when the CPU is short
    counts = {topic: (len(m), round(_rate(m), 2)) for topic, m in got.items() if len(m) > 1}
    world = query_json(client, "handover/gen3/status/world")
    detail = f"(count, rate) per topic {counts}; world RTF {world['real_time_factor']}"
    assert _rate(got["joint_states"]) == pytest.approx(rate, rel=0.05), detail
    # Every sample in its place: no gaps, no doubles (a count in a wall-clock window would
    # measure the VM's scheduling instead: a stalled world catches up in a burst).
    intervals = np.diff([m.stamp_ns for m in got["joint_states"]]) / 1e9
    assert intervals.min() >= 0.5 / rate and intervals.max() <= 1.5 / rate, detail
    # As many as the world's time in the window holds (its own clock, not ours).
    assert len(got["joint_states"]) >= 0.95 * world_s * rate, (world_s, detail)
    for camera in ("camera/color", "camera/depth"):
        assert _rate(got[camera]) == pytest.approx(30.0, rel=0.05), detail
    colour, depth, info = got["camera/color"][-1], got["camera/depth"][-1], got["camera/info"][-1]
    assert colour.format == "jpeg" and (colour.width, colour.height) == (424, 240)
    assert depth.encoding == "16UC1" and len(depth.data) == 424 * 240 * 2
    assert (info.width, info.height) == (424, 240) and info.fx > 0
    stamps = np.asarray([m.stamp_ns for m in got["joint_states"]])
    assert list(stamps) == sorted(stamps)
    # Stamped at acquisition on the world's clock, which lags ours by an amount that rises
    # while the CPU is short and falls as the world catches up, so it is compared with the
    # world's clock all through the window, not at its ends. A sample that reached us before
    # a query left was stamped before the world answered it (a stamp taken at the bridge, on
    # our clock, would be ahead of the world's whenever it lags), and the newest such sample
    # is fresh: at most half a second of the world's time behind it.
    arrived = np.asarray(arrivals["joint_states"])
    assert ((arrived - stamps) / 1e9).min() > -0.01, detail
    checked = 0
    for sent_ns, world_ns in polls:
        before = stamps[arrived < sent_ns]
        if before.size:
            checked += 1
            behind_s = (world_ns - before.max()) / 1e9
            assert -0.002 <= behind_s < 0.5, (behind_s, detail)
    assert checked >= len(polls) - 2, (checked, len(polls))


def test_kortex_backend_without_its_library_says_how_to_install(router, spawn) -> None:
    proc = spawn("robot_bridge", "--connect", router, "--backend", "kortex")
    assert proc.popen.wait(30) == 2
    assert "kortex_api" in proc.output() and "pip install" in proc.output()


def test_the_bridge_stops_cleanly_while_frames_stream(router, client, spawn) -> None:
    """SIGTERM with camera frames in flight: no traceback, no error line, exit status 0.

    The race behind issue 18's ``zenoh.ZError: Undeclared publisher`` (a frame callback
    publishing as the service closed) is tested deterministically in test_service.py; this
    is the bridge's whole stop, three times over.
    """
    spawn("world", "--connect", router)
    for _ in range(3):
        bridge = spawn("robot_bridge", "--connect", router)
        wait_for(lambda: alive_tokens(client, "handover/gen3/alive/robot_bridge"), 20)
        time.sleep(1.5)  # 30 fps of colour and depth arriving
        assert bridge.terminate() == 0, bridge.output()
        output = bridge.output()
        for marker in ("Traceback", "ZError", "ERROR", "Undeclared"):
            assert marker not in output, output
        wait_for(lambda: not alive_tokens(client, "handover/gen3/alive/robot_bridge"), 10)
