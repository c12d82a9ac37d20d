"""``robot_bridge --arm ros2``: a ROS 2 arm's JointState over rmw_zenoh, by name, on its stamps.

No ROS 2 installation was available: the tests publish what rmw_zenoh publishes (HARDWARE.md
§5: the key with its type hash, the CDR payload with its encapsulation header, the 33-byte
attachment) from a plain Zenoh session, on a router of its own as a ROS system has it.
"""

import math
import struct
import time

import numpy as np
import pytest

from common import schemas
from services.robot_bridge.ros2 import (
    JOINT_STATE,
    Ros2Config,
    _typestore,
    decode_joint_state,
    topic_key,
)
from tests.conftest import alive_tokens, free_port, query_json, wait_for, wait_listening

HARDWARE_MD_KEY = (
    "0/joint_states/sensor_msgs::msg::dds_::JointState_/"
    "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
)
FRANKA = [f"fr3_joint{i}" for i in range(1, 8)]
TYPESTORE = _typestore()


def _joint_state(names: list[str], stamp_ns: int, effort: bool = True) -> bytes:
    types = TYPESTORE.types
    header = types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](
            sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000
        ),
        frame_id="",
    )
    values = np.array([float(name[-1]) for name in names])  # joint N carries N
    message = types[JOINT_STATE](
        header=header,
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
    """rmw_zenoh's: sequence number, source timestamp, then 0x10 and a 16-byte GID."""
    return struct.pack("<qq", seq, time.time_ns()) + b"\x10" + bytes(range(16))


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
    from common.session import ZenohSettings, open_session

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
