"""``robot_bridge --arm ros2``: a ROS 2 arm's JointState over rmw_zenoh, by name, on its stamps,
and its wrist F/T sensor's WrenchStamped as the receiver's wrench at the object.

No ROS 2 installation was available: the tests publish what rmw_zenoh publishes (HARDWARE.md
§5: the key with its type hash, the CDR payload with its encapsulation header, the 33-byte
attachment) from a plain Zenoh session, on a router of its own as a ROS system has it, and
``handover emulate ros2-arm`` publishes the simulated arm so.
"""

import math
import struct
import time

import numpy as np
import pytest

from common import gen3, schemas
from common.ros2 import Ros2Publisher, attachment, header, topic_key, typestore
from common.session import ZenohSettings, open_session
from services.robot_bridge.ft_sensor import WristWrench
from services.robot_bridge.ros2 import JOINT_STATE, WRENCH_STAMPED, Ros2Config, decode_joint_state
from tests.conftest import alive_tokens, free_port, query_json, wait_for, wait_listening

HARDWARE_MD_KEY = (
    "0/joint_states/sensor_msgs::msg::dds_::JointState_/"
    "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
)
FRANKA = [f"fr3_joint{i}" for i in range(1, 8)]
TYPESTORE = typestore()


def _joint_state(names: list[str], stamp_ns: int, effort: bool = True) -> bytes:
    values = np.array([float(name[-1]) for name in names])  # joint N carries N
    message = TYPESTORE.types[JOINT_STATE](
        header=header(stamp_ns),
        name=names,
        position=values * 0.1,
        velocity=values * 0.01,
        effort=values if effort else np.array([], dtype=float),
    )
    return bytes(TYPESTORE.serialize_cdr(message, JOINT_STATE))


def test_the_key_and_type_hash_are_rmw_zenohs() -> None:
    expected_hash = HARDWARE_MD_KEY.rpartition("/")[2]
    assert TYPESTORE.hash_rihs01(JOINT_STATE) == expected_hash
    assert topic_key(0, "/joint_states", JOINT_STATE, expected_hash) == HARDWARE_MD_KEY


def test_the_payload_is_cdr_with_its_little_endian_encapsulation_header() -> None:
    assert _joint_state(FRANKA, 0)[:4] == bytes([0, 1, 0, 0])


def test_joints_are_taken_by_name_whatever_the_messages_order() -> None:
    shuffled = ["fr3_finger_joint1", *reversed(FRANKA)]  # a gripper joint too
    stamp, actuators = decode_joint_state(TYPESTORE, _joint_state(shuffled, 5_000_000_007), FRANKA)
    assert stamp == 5_000_000_007
    for n, actuator in enumerate(actuators, start=1):
        assert actuator["torque"] == n
        assert actuator["position"] == pytest.approx(math.degrees(0.1 * n))
        assert actuator["velocity"] == pytest.approx(math.degrees(0.01 * n))


@pytest.mark.parametrize(
    "payload, reason",
    [
        (_joint_state(FRANKA[:6], 1), "no joint 'fr3_joint7'"),
        (_joint_state(FRANKA, 1, effort=False), "no effort for 'fr3_joint1'"),
        (b"\x00\x01\x00\x00garbage", "not a CDR JointState"),
    ],
)
def test_a_message_that_lacks_what_the_system_reads_is_refused(payload, reason) -> None:
    with pytest.raises(ValueError, match=reason):
        decode_joint_state(TYPESTORE, payload, FRANKA)


def test_the_joint_list_must_name_seven_distinct_joints() -> None:
    with pytest.raises(ValueError, match="7 distinct joints"):
        Ros2Config(joints="a,b,c")
    with pytest.raises(ValueError, match="0–232"):
        Ros2Config(domain=300)


def _attachment(seq: int) -> bytes:
    return attachment(seq, time.time_ns(), bytes(range(16)))


def test_the_attachment_is_rmw_zenohs_33_bytes() -> None:
    """HARDWARE.md §5: i64 LE sequence number, i64 LE source timestamp, 0x10, a 16-byte GID."""
    made = attachment(7, 1_700_000_000_123_456_789, bytes(range(16)))
    assert len(made) == 33
    assert struct.unpack("<qq", made[:16]) == (7, 1_700_000_000_123_456_789)
    assert made[16] == 0x10 and made[17:] == bytes(range(16))
    with pytest.raises(ValueError, match="16 bytes"):
        attachment(1, 0, b"short")


def test_the_bridge_reads_a_ros_2_arm_on_its_own_router(router, client, spawn) -> None:
    ros_port = free_port()
    ros_router = f"tcp/127.0.0.1:{ros_port}"
    wait_listening(spawn("router", "--listen", ros_router), ros_port)
    spawn(
        "robot_bridge", "--connect", router, "--arm", "ros2", "--camera", "none",
        "--ros-connect", ros_router, "--ros-domain", "3", "--ros-topic", "/fr3/joint_states",
        "--ros-joints", ",".join(FRANKA),
    )  # fmt: skip
    wait_for(lambda: alive_tokens(client, "handover/gen3/alive/robot_bridge"), 20)
    ros = open_session(ZenohSettings(connect=[ros_router], connect_timeout_s=10))
    key = topic_key(3, "/fr3/joint_states", JOINT_STATE, TYPESTORE.hash_rihs01(JOINT_STATE))
    publisher = ros.declare_publisher(key)
    states: list[schemas.JointState] = []
    client.declare_subscriber(
        "handover/gen3/joint_states", lambda s: states.append(schemas.decode(s.payload.to_bytes()))
    )
    time.sleep(1.0)
    start = 1_700_000_000_000_000_000
    for seq in range(1, 41):
        stamp = start + seq * 25_000_000  # a 40 Hz driver's own clock
        publisher.put(_joint_state(list(reversed(FRANKA)), stamp), attachment=_attachment(seq))
        time.sleep(0.025)
    publisher.put(b"\x00\x01\x00\x00not a joint state", attachment=_attachment(41))
    wait_for(lambda: len(states) >= 35, 10)
    state = states[-1]
    assert state.name == list(schemas.JOINT_NAMES)
    assert state.effort == pytest.approx([1, 2, 3, 4, 5, 6, 7])
    assert state.position == pytest.approx([0.1 * n for n in range(1, 8)])
    assert (state.stamp_ns - start) % 25_000_000 == 0  # the header's stamp, not arrival
    status = wait_for(
        lambda: (
            (s := query_json(client, "handover/gen3/status/robot_bridge"))
            and s["rejected_by_reason"]
            and s
        ),
        5,
    )
    assert status["rejected_by_reason"] == {"backend": 1} and status["arm"] == "ros2"
    ros.close()


# ---- a wrist F/T sensor ----------------------------------------------------------------------
Q_HANDOVER = np.array(gen3.Q_HANDOVER)
KINEMATICS = gen3.Gen3Kinematics()
BIAS = np.array([1.5, -0.7, 3.0, 0.05, -0.02, 0.1])  # a sensor's own offset


def _sensor_reading(
    q: np.ndarray, force: np.ndarray, moment: np.ndarray, in_base: bool = False
) -> np.ndarray:
    """What a biased sensor at the tool frame reads when the receiver applies (force, moment)
    at the object's centre: the statics of hand and object, written out here on their own."""
    origin, rotation = KINEMATICS.tool_pose(q)
    mass = gen3.HAND_MASS + gen3.BOTTLE_MASS
    weight = np.array([0.0, 0.0, -9.81 * mass])
    hand = origin + rotation @ np.array(gen3.HAND_COM)
    bottle = origin + rotation @ np.array(gen3.GRASP_CENTRES_TOOL["power"])
    total_force = weight + force
    total_moment = (
        np.cross(hand - origin, weight * gen3.HAND_MASS / mass)
        + np.cross(bottle - origin, weight * gen3.BOTTLE_MASS / mass)
        + np.cross(bottle - origin, force)
        + moment
    )
    axes = np.eye(3) if in_base else rotation
    return np.concatenate([axes.T @ total_force, axes.T @ total_moment]) + BIAS


def _tared(in_base: bool = False, samples: int = 5) -> WristWrench:
    wrist = WristWrench(in_base=in_base, tare_samples=samples, kinematics=KINEMATICS)
    for _ in range(samples):
        reading = _sensor_reading(Q_HANDOVER, np.zeros(3), np.zeros(3), in_base)
        assert wrist(Q_HANDOVER, reading[:3], reading[3:]) is None  # taring: nothing out
    assert wrist.tared and wrist.bias == pytest.approx(BIAS)
    return wrist


@pytest.mark.parametrize("in_base", [False, True], ids=["sensor axes", "base axes"])
def test_a_wrist_sensor_reads_the_receivers_wrench_at_the_object_without_the_load(in_base) -> None:
    wrist = _tared(in_base)
    moved = Q_HANDOVER + np.array([0.2, -0.1, 0.3, 0.2, -0.3, 0.25, 0.4])  # another pose
    for q in (Q_HANDOVER, moved):
        untouched = _sensor_reading(q, np.zeros(3), np.zeros(3), in_base)
        force, moment = wrist(q, untouched[:3], untouched[3:])
        assert force == pytest.approx(np.zeros(3), abs=1e-9)  # the weight is not a wrench
        assert moment == pytest.approx(np.zeros(3), abs=1e-9)
        pull, twist = np.array([6.0, -1.0, 2.0]), np.array([0.1, 0.2, -0.3])
        reading = _sensor_reading(q, pull, twist, in_base)
        force, moment = wrist(q, reading[:3], reading[3:])
        assert force == pytest.approx(pull) and moment == pytest.approx(twist)


def test_a_wrist_reading_that_is_not_six_finite_numbers_is_refused() -> None:
    wrist = _tared()
    with pytest.raises(ValueError, match="3 forces and 3 moments"):
        wrist(Q_HANDOVER, np.array([1.0, math.nan, 0.0]), np.zeros(3))
    with pytest.raises(ValueError, match="at least one"):
        WristWrench(tare_samples=0, kinematics=KINEMATICS)


def _wrench_stamped(stamp_ns: int, reading: np.ndarray) -> object:
    types = TYPESTORE.types
    vector = types["geometry_msgs/msg/Vector3"]
    return types[WRENCH_STAMPED](
        header=header(stamp_ns, "ft_sensor_link"),
        wrench=types["geometry_msgs/msg/Wrench"](
            force=vector(*map(float, reading[:3])), torque=vector(*map(float, reading[3:]))
        ),
    )


def _kinova_joint_state(stamp_ns: int, q: np.ndarray) -> object:
    return TYPESTORE.types[JOINT_STATE](
        header=header(stamp_ns),
        name=list(schemas.JOINT_NAMES),
        position=q,
        velocity=np.zeros(7),
        effort=np.zeros(7),
    )


def test_the_bridge_publishes_a_wrist_sensors_wrench_at_the_object(router, client, spawn) -> None:
    ros_port = free_port()
    ros_router = f"tcp/127.0.0.1:{ros_port}"
    wait_listening(spawn("router", "--listen", ros_router), ros_port)
    spawn(
        "robot_bridge", "--connect", router, "--arm", "ros2", "--camera", "none",
        "--ros-connect", ros_router, "--ros-wrench-topic", "/ft_sensor/wrench",
    )  # fmt: skip
    wait_for(lambda: alive_tokens(client, "handover/gen3/alive/robot_bridge"), 20)
    ros = open_session(ZenohSettings(connect=[ros_router], connect_timeout_s=10))
    joints = Ros2Publisher(ros, 0, "/joint_states", JOINT_STATE)
    sensor = Ros2Publisher(ros, 0, "/ft_sensor/wrench", WRENCH_STAMPED)
    wrenches: list[schemas.Wrench] = []
    client.declare_subscriber(
        "handover/gen3/wrench", lambda s: wrenches.append(schemas.decode(s.payload.to_bytes()))
    )
    time.sleep(1.0)
    start = 1_700_000_000_000_000_000
    pull = np.array([8.0, 0.0, 0.0])
    sensor.put(_wrench_stamped(start, _sensor_reading(Q_HANDOVER, np.zeros(3), np.zeros(3))))
    time.sleep(0.3)
    joints.put(_kinova_joint_state(start, Q_HANDOVER))
    time.sleep(0.3)
    for i in range(1, 181):  # 100 readings of tare, then a pull at the object
        stamp = start + i * 5_000_000
        if i % 5 == 0:
            joints.put(_kinova_joint_state(stamp, Q_HANDOVER))
        time.sleep(0.004)
        applied = pull if i > 140 else np.zeros(3)
        sensor.put(_wrench_stamped(stamp, _sensor_reading(Q_HANDOVER, applied, np.zeros(3))))
    wait_for(lambda: len(wrenches) >= 80, 10)  # 180 readings after a pose, 100 of them tare
    time.sleep(0.3)
    assert len(wrenches) == 80 and all(w.source == "ft_sensor" for w in wrenches)
    assert wrenches[0].force == pytest.approx([0, 0, 0], abs=1e-3)  # tared: no load left
    assert wrenches[-1].force == pytest.approx(pull, abs=1e-3)
    assert wrenches[-1].torque == pytest.approx([0, 0, 0], abs=1e-3)
    assert (wrenches[-1].stamp_ns - start) % 5_000_000 == 0  # the header's stamp
    status = query_json(client, "handover/gen3/status/robot_bridge")
    assert status is not None and status["wrenches"] == len(wrenches)
    # The one reading before any joint state had no pose to be turned by: refused, counted.
    assert status["rejected_by_reason"] == {"backend": 1}
    ros.close()


def test_the_simulated_arm_reads_through_the_ros_2_path_as_the_world_has_it(
    router, client, spawn
) -> None:
    """``emulate ros2-arm`` puts the world's Kortex-style feedback on rmw_zenoh's keys, and
    ``robot_bridge --arm ros2`` reads it back to the same joint states, on the same stamps."""
    import msgpack

    spawn("world", "--connect", router, "--camera", "none")
    emulator = spawn("emulate", "ros2-arm", "--connect", router, "--rate", "100")
    spawn("robot_bridge", "--connect", router, "--arm", "ros2", "--camera", "none")
    feedback: dict[int, list[dict]] = {}
    states: list[schemas.JointState] = []
    client.declare_subscriber(
        "simhw/gen3/arm/feedback",
        lambda s: feedback.__setitem__(
            (body := msgpack.unpackb(s.payload.to_bytes()))["stamp_ns"], body["actuators"]
        ),
    )
    client.declare_subscriber(
        "handover/gen3/joint_states", lambda s: states.append(schemas.decode(s.payload.to_bytes()))
    )
    wait_for(lambda: len(states) >= 40, 60)
    assert "emulating the ros2-arm of gen3" in emulator.output()
    matched = [state for state in states[-20:] if state.stamp_ns in feedback]
    assert len(matched) >= 15
    for state in matched:
        actuators = feedback[state.stamp_ns]
        want = [math.remainder(math.radians(a["position"]), math.tau) for a in actuators]
        assert state.position == pytest.approx(want, abs=1e-9)
        assert state.effort == pytest.approx([a["torque"] for a in actuators])
    gaps = np.diff([state.stamp_ns for state in states[-20:]]) / 1e6
    assert np.median(gaps) == pytest.approx(25.0, abs=5.0)  # the bridge's 40 Hz of 100 Hz


def test_the_simulated_wrist_sensor_reads_the_receivers_pull_at_the_object(
    router, client, spawn
) -> None:
    """The world's F/T sensor (MuJoCo's, at the flange) through ``emulate ros2-arm`` and
    ``--ros-wrench-topic``: at rest the tare leaves nothing, and a pull reads as the force
    the world applies at the bottle, toward the receiver (world +x), its peak within 15 %."""
    spawn("world", "--connect", router, "--camera", "none")
    wait_for(lambda: alive_tokens(client, "handover/gen3/alive/world"), 20)
    spawn("emulate", "ros2-arm", "--connect", router, "--rate", "100")
    spawn(
        "robot_bridge", "--connect", router, "--arm", "ros2", "--camera", "none",
        "--ros-wrench-topic", "/force_torque_sensor_broadcaster/wrench",
    )  # fmt: skip
    wrenches: list[schemas.Wrench] = []
    client.declare_subscriber(
        "handover/gen3/wrench", lambda s: wrenches.append(schemas.decode(s.payload.to_bytes()))
    )
    wait_for(lambda: len(wrenches) >= 30, 60)
    at_rest = np.array([w.force for w in wrenches[-20:]])
    assert np.abs(at_rest.mean(axis=0)) == pytest.approx(np.zeros(3), abs=0.3)
    before = len(wrenches)
    started = query_json(client, "handover/gen3/sim/trial?subject=s01;action=pull;index=0")
    assert started and started["ok"], started
    wait_for(
        lambda: (r := query_json(client, "handover/gen3/sim/result")) and r["phase"] == "done", 30
    )
    result = query_json(client, "handover/gen3/sim/result")
    assert result is not None and result["object"] == "robot"  # no one let go: it was pulled
    forces = np.array([w.force for w in wrenches[before:]])
    peak = forces[np.argmax(np.linalg.norm(forces, axis=1))]
    print(f"RESULT wrist_peak_n={np.linalg.norm(peak):.3f} world_peak_n={result['peak_force_n']}")
    assert np.linalg.norm(peak) == pytest.approx(result["peak_force_n"], rel=0.15), (
        peak,
        result["peak_force_n"],
    )
    assert peak[0] > 0.8 * np.linalg.norm(peak)  # toward the receiver
