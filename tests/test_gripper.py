"""gripper: the command gate, the SDH line protocol, and the service against the world."""

import json
import threading
import time

import numpy as np
import pytest

from common import keys, schemas
from services.gripper.control import (
    CommandGate,
    clamp_targets,
    is_holding,
    pad_pressure_percent,
)
from services.gripper.sdh import SdhClient, SdhError
from sim.hardware import SdhEmulator
from tests.conftest import alive_tokens, query_json, wait_for

NOW = 1_800_000_000_000_000_000
MS = 1_000_000


def test_targets_are_clamped_into_the_axis_ranges() -> None:
    # A base rotation measured at −0.001° must not make the SDH refuse a release (E3).
    clamped = clamp_targets(np.array([-0.001, -95.0, 20.0, 0, 0, 0, 91.0]))
    assert list(clamped) == [0.0, -90.0, 20.0, 0.0, 0.0, 0.0, 90.0]


def test_pad_pressure_is_the_mean_over_loaded_taxels() -> None:
    pads = np.zeros((6, 13, 6), dtype=int)
    pads[1, 5:7, 2:4] = 4095  # four taxels at full scale
    pads[3, 0, 0] = 819  # one at 20 %
    assert np.allclose(pad_pressure_percent(pads), [0, 100, 0, 20, 0, 0])
    assert is_holding(pads) and not is_holding(np.zeros((6, 13, 6)))


class TestCommandGate:
    def test_fresh_grasp_commands_pass(self) -> None:
        assert CommandGate().refuse("grasp_pinch", -1, NOW - 10 * MS, NOW, False) is None

    def test_stale_and_future_commands_are_refused(self) -> None:
        gate = CommandGate()
        assert "stale" in gate.refuse("grasp_power", -1, NOW - 600 * MS, NOW, False)
        assert "future" in gate.refuse("hold", -1, NOW + 300 * MS, NOW, False)

    def test_a_release_must_name_a_known_release_decision(self) -> None:
        gate = CommandGate()
        assert "names no release decision" in gate.refuse("release", -1, NOW, NOW, True)
        assert "not a known release" in gate.refuse("release", 4, NOW, NOW, True)
        gate.note_decision(4, False, NOW)  # a keep decision never authorises a release
        assert "not a known release" in gate.refuse("release", 4, NOW, NOW, True)
        gate.note_decision(5, True, NOW - 5 * MS)
        assert gate.refuse("release", 5, NOW, NOW, True) is None
        assert "stale" in gate.refuse("release", 5, NOW + 600 * MS, NOW + 600 * MS, True)

    def test_a_command_that_overtook_its_decision_may_wait_for_it(self) -> None:
        gate = CommandGate()
        assert gate.awaits_decision("release", 7, NOW)  # not seen yet: it may come
        assert not gate.awaits_decision("release", -1, NOW)  # names nothing: refused at once
        assert not gate.awaits_decision("grasp_pinch", 7, NOW)
        gate.note_decision(7, True, NOW)
        assert not gate.awaits_decision("release", 7, NOW)
        # A restarted controller reuses seqs: an old release of that seq is no authority,
        # and the newer decision of the seq (a keep here) replaces it.
        assert gate.awaits_decision("release", 7, NOW + 600 * MS)
        gate.note_decision(7, False, NOW + 600 * MS)
        assert "not a known release" in gate.refuse(
            "release", 7, NOW + 600 * MS, NOW + 600 * MS, True
        )

    def test_open_needs_a_decision_only_while_holding(self) -> None:
        gate = CommandGate()
        assert gate.refuse("open", -1, NOW, NOW, False) is None
        assert gate.refuse("open", -1, NOW, NOW, True) is not None

    def test_memory_is_bounded(self) -> None:
        gate = CommandGate(decision_memory=8)
        for seq in range(100):
            gate.note_decision(seq, True, NOW)
        assert len(gate.releases) == 8 and 99 in gate.releases and 0 not in gate.releases


class EmulatorTransport:
    """The simulated SDH's interpreter, in memory, as the client's transport."""

    def __init__(self) -> None:
        self.emulator = SdhEmulator(np.zeros(7))
        self.angles = np.array([10.0, -5.0, 60.0, -5.0, 60.0, -5.0, 60.0])
        self.pads = np.arange(6 * 13 * 6).reshape(6, 13, 6) % 4096

    def exchange(self, line: str) -> str:
        return self.emulator.command(line, self.angles, np.zeros(7), self.pads)

    def close(self) -> None:
        pass


def test_sdh_line_protocol_round_trip() -> None:
    transport = EmulatorTransport()
    sdh = SdhClient(transport)
    assert np.allclose(sdh.positions(), transport.angles)
    sdh.set_speeds(np.full(7, 20.0))
    sdh.set_targets(np.array([10.0, 0, 30, 0, 30, 0, 30]))
    assert sdh.move() == pytest.approx(max(abs(30 - 60), 5) / 20.0, rel=1e-3)
    assert np.array_equal(sdh.tactile(), transport.pads)
    setpoint = transport.emulator.setpoint(transport.angles.copy(), 0.5)
    assert setpoint[2] == pytest.approx(60 - 10.0)  # 20 °/s for 0.5 s toward 30°
    sdh.stop()
    assert np.allclose(transport.emulator.setpoint(transport.angles.copy(), 0.5), transport.angles)
    with pytest.raises(SdhError, match="E3"):
        sdh.set_targets(np.array([10.0, 0, 130, 0, 30, 0, 30]))  # beyond ±90°
    assert transport.exchange("p=1,2") == "E4"
    assert transport.exchange("wave") == "E1"


def _command(seq: int, command: str, decision_seq: int, issuer: str) -> bytes:
    return schemas.encode(
        schemas.GripperCommand(
            stamp_ns=time.time_ns(),
            seq=seq,
            robot="gen3",
            command=command,
            decision_seq=decision_seq,
            issuer=issuer,
        )
    )


def _release_decision(seq: int, stamp_ns: int | None = None, release: bool = True) -> bytes:
    return schemas.encode(
        schemas.ReleaseDecision(
            stamp_ns=time.time_ns() if stamp_ns is None else stamp_ns,
            seq=seq,
            robot="gen3",
            release=release,
            policy="fusion",
            reason="test",
            action="pull",
            grasped=True,
            evidence_stamps={},
            onset_ns=1,
            latency_ms=1.0,
        )
    )


@pytest.mark.parametrize("grasp", ["power", "pinch"])
def test_gripper_releases_only_on_a_named_decision(router, client, spawn, grasp) -> None:
    spawn("world", "--connect", router, "--camera", "none")
    spawn("gripper", "--connect", router)
    wait_for(lambda: alive_tokens(client, "handover/gen3/alive/gripper"), 20)
    wait_for(lambda: alive_tokens(client, "handover/gen3/alive/world"), 20)
    assert query_json(client, f"handover/gen3/sim/reset?grasp={grasp}", timeout=5)["ok"]
    states: list[schemas.GripperState] = []
    subscriber = client.declare_subscriber(
        "handover/gen3/gripper/state", lambda s: states.append(schemas.decode(s.payload.to_bytes()))
    )
    commands = client.declare_publisher(keys.topic_key("gen3", "gripper/command"))
    decisions = client.declare_publisher(keys.topic_key("gen3", "decision"))
    commands.put(_command(0, f"grasp_{grasp}", -1, "test"))
    wait_for(lambda: states and states[-1].grasp == grasp and states[-1].holding, 15)
    trial = query_json(client, "handover/gen3/sim/trial?subject=s05;action=pull;index=1", 5)
    assert trial["ok"], trial
    wait_for(lambda: query_json(client, "handover/gen3/sim/result")["phase"] == "acting", 10)
    time.sleep(0.8)
    commands.put(_command(1, "release", 41, "intruder"))  # no such decision
    commands.put(_command(2, "release", -1, "intruder"))
    time.sleep(0.5)
    assert query_json(client, "handover/gen3/sim/result")["object"] == "robot"
    status = query_json(client, "handover/gen3/status/gripper")
    assert status["rejected_by_reason"] == {"command": 2}
    # A keep and then the release on one joint state, so on one stamp: PROTOCOL.md refuses
    # only stamps that go back, so the release is taken as the message of its own it is.
    stamp = time.time_ns()
    decisions.put(_release_decision(40, stamp, release=False))
    decisions.put(_release_decision(41, stamp))
    decisions.put(_release_decision(41, stamp))  # the same message again: not used twice
    time.sleep(0.2)
    commands.put(_command(3, "release", 41, "fusion"))
    wait_for(lambda: query_json(client, "handover/gen3/sim/result")["object"] != "robot", 5)
    result = query_json(client, "handover/gen3/sim/result")
    assert result["object"] == "human", json.dumps(result)
    assert result["peak_force_n"] >= 5.0 and result["released_ns"] > result["onset_ns"]
    wait_for(lambda: states[-1].grasp == "released" and not states[-1].holding, 10)
    status = query_json(client, "handover/gen3/status/gripper")
    assert status["rejected_by_reason"] == {"command": 2} and status["repeated"] == 1
    executed = status["executed"]
    assert [(e["command"], e["decision_seq"]) for e in executed] == [
        (f"grasp_{grasp}", -1),
        ("release", 41),
    ]
    subscriber.undeclare()


def test_a_set_up_after_a_release_waits_for_the_gripper_to_act_on_it(router, client, spawn) -> None:
    """A release command can reach the gripper after its decision has scored the run; one
    carried out after the next reset drops that trial's bottle, and the grasp that follows
    closes on nothing for good (sealed round 21's "the gripper did not grasp (closing)")."""
    from tools.lab_client import Lab

    spawn("world", "--connect", router, "--camera", "none")
    spawn("gripper", "--connect", router)
    wait_for(lambda: alive_tokens(client, "handover/gen3/alive/gripper"), 20)
    wait_for(lambda: alive_tokens(client, "handover/gen3/alive/world"), 20)
    lab = Lab(client, "gen3")
    try:
        assert query_json(client, "handover/gen3/sim/reset?grasp=pinch", timeout=5)["ok"]
        lab.grasp("pinch")
        before = lab.let_go_seen
        assert not lab.wait_for_let_go(before, timeout_s=0.3)  # no release: none begun
        client.put(keys.topic_key("gen3", "decision"), _release_decision(41))
        late = threading.Timer(
            0.3,
            lambda: client.put(
                keys.topic_key("gen3", "gripper/command"), _command(7, "release", 41, "fusion")
            ),
        )
        late.start()
        assert lab.wait_for_let_go(before)
        late.join()
        assert query_json(client, "handover/gen3/sim/reset?grasp=pinch", timeout=5)["ok"]
        lab.grasp("pinch", timeout_s=5.0)
        assert query_json(client, "handover/gen3/sim/result")["object"] == "robot"
        # Without the wait: a release carried out after the reset (the world's reset takes
        # longer than a decision stays fresh, so here the decision comes after it too).
        assert query_json(client, "handover/gen3/sim/reset?grasp=pinch", timeout=5)["ok"]
        client.put(keys.topic_key("gen3", "decision"), _release_decision(42))
        client.put(keys.topic_key("gen3", "gripper/command"), _command(8, "release", 42, "fusion"))
        wait_for(lambda: query_json(client, "handover/gen3/sim/result")["object"] == "dropped", 5)
        with pytest.raises(RuntimeError, match="did not grasp"):
            lab.grasp("pinch", timeout_s=2.0)
    finally:
        lab.close()


def test_sdh_backend_without_a_hand_fails_clearly(router, spawn) -> None:
    proc = spawn("gripper", "--connect", router, "--backend", "sdh", "--port", "/dev/no-sdh")
    assert proc.popen.wait(30) == 2
    assert "cannot open the SDH's link: cannot open /dev/no-sdh" in proc.output()


@pytest.mark.parametrize("grasp", ["power", "pinch"])
def test_grasps_converge_and_hold_in_the_lab(grasp: str) -> None:
    """The thesis's gains (Tables 3.1, 3.2) on the simulated SDH: each pad at its reference."""
    from services.gripper.control import PINCH, POWER, GraspController
    from sim.lab import Lab

    lab = Lab()
    lab.reset(grasp=grasp)
    gains = POWER if grasp == "power" else PINCH
    if grasp == "pinch":
        # A reset leaves the pinch as this controller finishes it; start it from a light
        # touch (every distal pad near 4 %) so that it has its whole grasp to do.
        contact = lab.grasp_targets(squeeze=False)
        touch = np.where(np.arange(7) % 2 == 1, 0.03, -0.03) * (np.arange(7) > 0)
        lab.set_finger_targets(contact + touch)
        lab.step(0.3)
        assert pad_pressure_percent(lab.tactile())[[1, 3, 5]].max() < 6.0
    controller = GraspController(gains)
    setpoint = np.degrees(lab.data.ctrl[lab.sdh_actuators])
    for _ in range(400):  # 8 s at the service's 50 Hz
        pads = lab.tactile()
        setpoint = controller.step(pads, setpoint, 0.02)
        if controller.done:
            break
        lab.set_finger_targets(np.radians(setpoint))
        lab.step(0.02)
        assert lab.object_holder == "robot"
    halted_at = pad_pressure_percent(pads)
    assert controller.done, halted_at
    controlled = [1, 3, 5] if gains.coupled else range(6)  # pinch: the distal pads
    for pad in controlled:
        assert abs(halted_at[pad] - gains.p_ref[pad]) <= gains.threshold[pad] + 1e-9, halted_at
    lab.step(1.0)  # halted, the hand holds its set points and the object
    assert lab.object_holder == "robot"
    held = pad_pressure_percent(lab.tactile())
    for pad in controlled:
        assert abs(held[pad] - gains.p_ref[pad]) <= 2 * gains.threshold[pad] + 0.5, held


class FlakyTransport(EmulatorTransport):
    """An SDH whose link drops the first target line it is sent."""

    def __init__(self) -> None:
        super().__init__()
        self.failures = 0

    def exchange(self, line: str) -> str:
        if line.startswith("p=") and self.failures == 0:
            self.failures += 1
            raise SdhError("link dropped")
        return super().exchange(line)


def test_a_release_that_meets_an_sdh_fault_is_retried_while_fresh(router) -> None:
    from common.session import ZenohSettings
    from services.gripper.service import Gripper

    flaky = FlakyTransport()
    gripper = Gripper(
        "gen3", ZenohSettings(connect=[router]), hand_factory=lambda _session: SdhClient(flaky)
    )
    gripper.start()
    try:
        gripper.gate.note_decision(5, True, time.time_ns())
        command = schemas.GripperCommand(
            stamp_ns=time.time_ns(),
            seq=0,
            robot="gen3",
            command="release",
            decision_seq=5,
            issuer="fusion",
        )
        gripper.commands.put((time.monotonic_ns(), command))
        wait_for(lambda: gripper.grasp == "releasing", 5)
        assert flaky.failures == 1
        assert [e["decision_seq"] for e in gripper.executed] == [5]
        assert "link dropped" in gripper.counters.snapshot()["last_error"]
    finally:
        gripper.close()
