"""The real SDH path end to end: its line on a pty or TCP, its DSACON32m on another.

The gripper's ``--hand sdh`` code, pyserial included, runs against ``handover emulate sdh``
and ``handover emulate dsacon`` (byte-level, over the simulated world): the hand is brought
up as the ROS driver does it, a grasp converges on the tactile pressures of the thesis's
Tables 3.1 and 3.2 read through the tactile controller's frames, a release opens the hand,
and a grasp is refused while the pads are stale.
"""

import struct
import time
from pathlib import Path

import numpy as np
import pytest

from common import keys, schemas
from services.gripper import dsacon
from services.gripper.control import PINCH, POWER, pad_pressure_percent
from services.gripper.sdh import LinkLineTransport, SdhClient, SdhError
from sim.emulators import SdhLineEmulator, Served
from sim.hardware import SdhEmulator
from tests.conftest import alive_tokens, query_json, wait_for
from tests.test_gripper import _command, _release_decision


class InMemoryHand:
    """The simulated SDH's interpreter without a world: fixed angles and pads."""

    def __init__(self) -> None:
        self.emulator = SdhEmulator(np.zeros(7), powered=np.zeros(7))  # as a hand powers up
        self.angles = np.array([10.0, -5.0, 60.0, -5.0, 60.0, -5.0, 60.0])
        self.lines: list[str] = []

    def exchange(self, line: str) -> str:
        self.lines.append(line)
        return self.emulator.command(line, self.angles, np.zeros(7), np.zeros((6, 13, 6)))


class ListTransport:
    def __init__(self, hand: InMemoryHand) -> None:
        self.exchange = hand.exchange

    def close(self) -> None:
        pass


@pytest.mark.parametrize("endpoint", ["pty", "tcp:127.0.0.1:0"])
def test_the_hand_is_brought_up_as_the_ros_driver_does_it(endpoint: str) -> None:
    hand = InMemoryHand()
    served = Served(SdhLineEmulator(hand.exchange), endpoint)
    client = SdhClient(LinkLineTransport(served.path))
    try:
        assert client.bring_up() == "sim-0.1"
        assert hand.lines == [
            "ver",
            "power",
            "stop",
            "con=0",
            "ilim=0.500,0.500,0.500,0.500,0.500,0.500,0.500",
            "power=1,1,1,1,1,1,1",
        ]
        assert hand.emulator.powered.all() and np.allclose(hand.emulator.current_a, 0.5)
        assert np.allclose(client.positions(), hand.angles)
    finally:
        client.close()
        served.close()
    assert hand.emulator.powered.all()  # closing leaves the axes powered: a grip stays held


def test_a_hand_already_up_is_left_as_it_is_so_a_squeeze_stays_on() -> None:
    hand = InMemoryHand()
    hand.emulator.powered[:] = True  # the gripper restarted; the hand did not
    hand.emulator.goal_deg = np.full(7, 30.0)  # squeezing past where the fingers stand
    client = SdhClient(ListTransport(hand))
    assert client.bring_up() == "sim-0.1"
    assert hand.lines == ["ver", "power", "con"]
    assert np.allclose(hand.emulator.goal_deg, 30.0)


def test_an_unpowered_axis_holds_where_it_is() -> None:
    emulator = SdhEmulator(np.zeros(7))
    assert emulator.command("power=1,1,0,1,1,1,1", np.zeros(7), np.zeros(7), np.zeros(1)) == (
        "POWER=1,1,0,1,1,1,1"
    )
    emulator.command("p=0,30,30,30,30,30,30", np.zeros(7), np.zeros(7), np.zeros(1))
    emulator.command("m", np.zeros(7), np.zeros(7), np.zeros(1))
    setpoint = emulator.setpoint(np.zeros(7), 0.1)
    assert setpoint[2] == 0.0 and setpoint[1] == pytest.approx(4.0)  # 40 °/s for 0.1 s


def test_a_silent_line_is_an_error_that_names_it() -> None:
    served = Served(SdhLineEmulator(lambda _line: None), "pty")
    client = SdhClient(LinkLineTransport(served.path, timeout_s=0.2))
    try:
        with pytest.raises(SdhError, match=f"no answer from the SDH to 'ver'.*{served.path}"):
            client.bring_up()
    finally:
        client.close()
        served.close()


def _binary(code: int, values: tuple[float, ...] = (), crc: bool = True) -> bytes:
    """A request in SDHLibrary's binary form (sSDHBinaryRequest)."""
    body = struct.pack(f"<B{len(values)}f", len(values), *values)
    request = bytes([code, len(body) + (2 if crc else 0)]) + body
    return request + (struct.pack("<H", dsacon.crc16(request)) if crc else b"")


def test_sdhlibrarys_binary_form_is_answered_in_kind() -> None:
    hand = InMemoryHand()
    emulator = SdhLineEmulator(hand.exchange)
    reply = emulator.receive(_binary(0xA4, (1.0,) * 7) + _binary(0x83, crc=False), 0.0)
    power, pos = reply[: 2 + reply[1]], reply[2 + reply[1] :]
    assert power[:4] == bytes([0xA4, 32, 7, 0])  # code, size, count, status 0
    assert struct.unpack_from("<7f", power, 4) == (1.0,) * 7
    assert struct.unpack_from("<H", power, 32)[0] == dsacon.crc16(power[:32])
    assert pos[:4] == bytes([0x83, 30, 7, 0]) and len(pos) == 32  # no CRC asked, none sent
    assert np.allclose(struct.unpack_from("<7f", pos, 4), hand.angles)
    assert hand.emulator.powered.all() and hand.lines == ["power=1.0000,1.0000,1.0000,1.0000,"
        "1.0000,1.0000,1.0000", "pos"]  # fmt: skip
    # Out of range: the ASCII error's number as the status; a bad CRC: no answer at all.
    assert emulator.receive(_binary(0x85, (0.0, 0, 130, 0, 0, 0, 0)), 0.0)[:4] == bytes(
        [0x85, 4, 0, 3]
    )
    spoiled = bytearray(_binary(0x83))
    spoiled[-1] ^= 0xFF
    assert emulator.receive(bytes(spoiled), 0.0) == b"" and emulator.crc_errors == 1
    # ASCII still works after binary, on the same line.
    assert emulator.receive(b"ver\r\n", 0.0) == b"VER=sim-0.1\r\n"


def _emulator(spawn, router: str, device: str, link: Path, *extra: str):
    proc = spawn("emulate", device, "--connect", router, "--link", str(link), *extra)
    wait_for(lambda: link.exists() or not proc.alive(), 20)
    assert proc.alive(), proc.output()
    return proc


@pytest.mark.parametrize("grasp", ["power", "pinch"])
def test_the_real_sdh_path_grasps_and_releases_through_both_emulators(
    router, client, spawn, tmp_path, grasp
) -> None:
    spawn("world", "--connect", router, "--camera", "none")
    _emulator(spawn, router, "sdh", tmp_path / "sdh")
    # Pads of 6 × 14 cells, as the Gazebo model has them: the gripper takes the sizes the
    # controller reports and maps them onto the schema's 13 × 6.
    dsacon = _emulator(spawn, router, "dsacon", tmp_path / "dsacon", "--pad-cells", "6x14")
    gripper = spawn(
        "gripper", "--connect", router, "--hand", "sdh", "--port", str(tmp_path / "sdh"),
        "--tactile-port", str(tmp_path / "dsacon"),
    )  # fmt: skip
    wait_for(lambda: alive_tokens(client, "handover/gen3/alive/world"), 30)
    wait_for(lambda: alive_tokens(client, "handover/gen3/alive/gripper"), 30)
    assert query_json(client, f"handover/gen3/sim/reset?grasp={grasp}", timeout=5)["ok"]
    states: list[schemas.GripperState] = []
    pads: list[schemas.Tactile] = []
    client.declare_subscriber(
        "handover/gen3/gripper/state", lambda s: states.append(schemas.decode(s.payload.to_bytes()))
    )
    client.declare_subscriber(
        "handover/gen3/tactile", lambda s: pads.append(schemas.decode(s.payload.to_bytes()))
    )
    commands = client.declare_publisher(keys.topic_key("gen3", "gripper/command"))
    decisions = client.declare_publisher(keys.topic_key("gen3", "decision"))
    wait_for(lambda: states, 20)  # the tactile frames flow: the gripper ticks
    commands.put(_command(0, f"grasp_{grasp}", -1, "test"))
    wait_for(lambda: states[-1].grasp == grasp and states[-1].holding, 20)
    # The pads the controller halted on: those published in the tick the grasp was done.
    halted = next(state.stamp_ns for state in states if state.grasp == grasp)
    [at_halt] = [message for message in list(pads) if message.stamp_ns == halted]
    pressure = pad_pressure_percent(np.array(at_halt.pads))
    gains = POWER if grasp == "power" else PINCH
    controlled = [1, 3, 5] if gains.coupled else range(6)  # pinch: the distal pads
    for pad in controlled:
        assert abs(pressure[pad] - gains.p_ref[pad]) <= gains.threshold[pad] + 1e-9, pressure
    status = query_json(client, "handover/gen3/status/gripper")
    assert status["hand"] == "sdh" and status["holding"]
    link = status["tactile_link"]
    assert link["pads"] == ["6x14"] * 6 and link["frames"] > 5 and link["crc_errors"] == 0
    assert "the SDH (sim-0.1) is up" in gripper.output()
    assert "pads 6×14, 6×14, 6×14, 6×14, 6×14, 6×14, 30 fps" in gripper.output()
    decisions.put(_release_decision(7))
    time.sleep(0.2)
    commands.put(_command(1, "release", 7, "fusion"))
    wait_for(lambda: states[-1].grasp == "released" and not states[-1].holding, 15)
    # The tactile controller unplugged: no pads, so no grasp is driven on old ones.
    dsacon.terminate()
    time.sleep(0.6)
    commands.put(_command(2, f"grasp_{grasp}", -1, "test"))
    wait_for(
        lambda: (
            "the tactile pads are stale"
            in str(query_json(client, "handover/gen3/status/gripper")["last_error"])
            or "the tactile pads are stale" in gripper.output()
        ),
        10,
    )
    assert query_json(client, "handover/gen3/status/gripper")["rejected_by_reason"] == {
        "command": 1
    }
