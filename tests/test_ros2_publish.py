"""``handover ros2-publish``: decisions and gripper commands out as rmw_zenoh publishes them.

No ROS 2 installation was available: the samples are read back as a ROS 2 subscriber gets
them from rmw_zenoh (HARDWARE.md §5: key with type hash, CDR, the 33-byte attachment),
with rosbags.
"""

import json
import struct
import time

import pytest

from common import schemas
from common.ros2 import topic_key, typestore
from common.session import ZenohSettings, open_session
from tests.conftest import free_port, wait_for, wait_listening

TYPES = typestore()
STRING, BOOL = "std_msgs/msg/String", "std_msgs/msg/Bool"


def _decision(seq: int, release: bool) -> schemas.ReleaseDecision:
    return schemas.ReleaseDecision(
        stamp_ns=1_700_000_000_000_000_000 + seq,
        seq=seq,
        robot="gen3",
        release=release,
        policy="fusion",
        reason="pull and a grasp" if release else "a push",
        action="pull" if release else "push",
        grasped=True,
        evidence_stamps={"action": 1, "fingertips": 2},
        onset_ns=1,
        latency_ms=180.0,
    )


@pytest.mark.timeout(120)
def test_decisions_and_gripper_commands_reach_ros_2_as_rmw_zenoh_has_them(
    router, client, spawn
) -> None:
    ros_port = free_port()
    ros_router = f"tcp/127.0.0.1:{ros_port}"
    wait_listening(spawn("router", "--listen", ros_router), ros_port)
    republisher = spawn("ros2-publish", "--connect", router, "--ros-connect", ros_router)
    wait_for(lambda: "republishing to ROS 2 domain 0" in republisher.output(), 20)
    ros = open_session(ZenohSettings(connect=[ros_router], connect_timeout_s=10))
    got: list[tuple[str, bytes, bytes]] = []
    ros.declare_subscriber(
        "0/handover/**",
        lambda s: got.append(
            (
                str(s.key_expr),
                s.payload.to_bytes(),
                s.attachment.to_bytes() if s.attachment else b"",
            )
        ),
    )
    time.sleep(1.0)
    decisions = client.declare_publisher("handover/gen3/decision")
    commands = client.declare_publisher("handover/gen3/gripper/command")
    decisions.put(schemas.encode(_decision(1, release=False)))
    decisions.put(schemas.encode(_decision(2, release=True)))
    commands.put(
        schemas.encode(
            schemas.GripperCommand(
                stamp_ns=5, seq=1, robot="gen3", command="release", decision_seq=2, issuer="fusion"
            )
        )
    )
    decisions.put(b"\x81\xa6schema\xa3bad")  # not a decision: refused, counted
    wait_for(lambda: len(got) >= 5, 10)
    time.sleep(0.3)
    by_key: dict[str, list[tuple[bytes, bytes]]] = {}
    for key, payload, attachment in got:
        by_key.setdefault(key, []).append((payload, attachment))
    decision_key = topic_key(0, "/handover/gen3/decision", STRING, TYPES.hash_rihs01(STRING))
    release_key = topic_key(0, "/handover/gen3/release", BOOL, TYPES.hash_rihs01(BOOL))
    command_key = topic_key(0, "/handover/gen3/gripper/command", STRING, TYPES.hash_rihs01(STRING))
    assert set(by_key) == {decision_key, release_key, command_key}
    texts = [TYPES.deserialize_cdr(p, STRING).data for p, _ in by_key[decision_key]]
    assert [json.loads(t)["release"] for t in texts] == [False, True]
    assert json.loads(texts[1])["schema"] == "handover.ReleaseDecision/1"
    assert [TYPES.deserialize_cdr(p, BOOL).data for p, _ in by_key[release_key]] == [False, True]
    command = json.loads(TYPES.deserialize_cdr(by_key[command_key][0][0], STRING).data)
    assert command["command"] == "release" and command["decision_seq"] == 2
    for samples in by_key.values():  # each publisher numbers its own samples from 1
        attachments = [attachment for _, attachment in samples]
        assert all(len(a) == 33 and a[16] == 0x10 for a in attachments)
        assert [struct.unpack("<q", a[:8])[0] for a in attachments] == list(
            range(1, len(samples) + 1)
        )
        assert len({a[17:] for a in attachments}) == 1  # one GID a publisher
    assert republisher.terminate() == 0
    assert "refused {'SchemaError': 1}" in republisher.output()
    assert "republished {'decision': 2, 'gripper/command': 1}" in republisher.output()
    ros.close()
