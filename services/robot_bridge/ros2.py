"""Any ROS 2 arm (Franka, UR, Kinova under ros2_control): its ``sensor_msgs/JointState``
read straight from rmw_zenoh's keys and decoded with rosbags, no ROS installation needed.

rmw_zenoh (HARDWARE.md §5) puts a topic on ``<domain>/<name>/<DDS type>/<type hash>``
with a CDR payload (its 4-byte encapsulation header first). The source subscribes to
``<domain>/<topic>/sensor_msgs::msg::dds_::JointState_/*``, so a publisher of another ROS
release (another hash; Humble's rmw_zenoh sends none) is still read, with one warning. It
joins the ROS router itself with ``--ros-connect tcp/HOST:7447`` (a client session of its
own) or, without it, reads the bridge's own session (a router that routes both). Joints are
mapped by name (``--ros-joints``, this system's joint_1 … joint_7 in order: Kinova's
ros2_kortex names by default; ``fr3_joint1,…`` for a Franka); a message that lacks one, or
has no positions, velocities and efforts for it, is counted as bad, never guessed. Stamps
are the message header's (the driver's clock); a zero stamp is replaced by the receipt time.
No ROS 2 installation was available here: the tests publish what rmw_zenoh publishes
(key, hash, CDR, the 33-byte attachment) from a plain Zenoh session.
"""

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from common.flags import setting
from common.schemas import JOINT_NAMES
from common.session import ZenohSettings, close_session, open_session

JOINT_STATE = "sensor_msgs/msg/JointState"
log = logging.getLogger("handover.robot_bridge")


def dds_type(msgtype: str) -> str:
    """rmw_zenoh's name of a ROS type: ``sensor_msgs/msg/JointState`` → ``…::dds_::JointState_``."""
    package, kind, name = msgtype.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def topic_key(domain: int, topic: str, msgtype: str, type_hash: str) -> str:
    return f"{domain}/{topic.strip('/')}/{dds_type(msgtype)}/{type_hash}"


def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def decode_joint_state(
    typestore: Any, cdr: bytes, joints: list[str]
) -> tuple[int, list[dict[str, float]]]:
    """(header stamp ns, ``joints``' actuators in Kortex's units) of one CDR JointState."""
    try:
        message = typestore.deserialize_cdr(cdr, JOINT_STATE)
    except Exception as error:  # rosbags raises whatever its parser meets
        raise ValueError(f"not a CDR JointState ({type(error).__name__}: {error})") from None
    index = {name: i for i, name in enumerate(message.name)}
    actuators = []
    for name in joints:
        i = index.get(name)
        if i is None:
            raise ValueError(f"no joint {name!r} in {list(message.name)}")
        values = []
        for field in ("position", "velocity", "effort"):
            series = getattr(message, field)
            if len(series) <= i:
                raise ValueError(f"no {field} for {name!r} (this system reads all three)")
            values.append(float(series[i]))
        position, velocity, effort = values
        actuators.append(
            {
                "position": math.degrees(position) % 360.0,
                "velocity": math.degrees(velocity),
                "torque": effort,
            }
        )
    stamp = message.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec), actuators


@dataclass(frozen=True)
class Ros2Config:
    domain: int = setting(0, "the ROS domain id", aliases=("--ros-domain",))
    topic: str = setting("/joint_states", "the JointState topic", aliases=("--ros-topic",))
    joints: str = setting(
        ",".join(JOINT_NAMES),
        "the arm's joint names, comma-separated, in this system's joint_1 … joint_7 order",
        aliases=("--ros-joints",),
    )
    connect: str = setting(
        "", "the rmw_zenoh router (tcp/HOST:7447); empty: the bridge's own session",
        env="ROS_ZENOH_CONNECT", aliases=("--ros-connect",),
    )  # fmt: skip

    def __post_init__(self) -> None:
        if not 0 <= self.domain <= 232:
            raise ValueError(f"a ROS domain id is 0–232, not {self.domain}")
        if not self.topic.strip("/"):
            raise ValueError("the JointState topic must not be empty")
        names = self.joint_names
        if len(names) != len(JOINT_NAMES) or len(set(names)) != len(names):
            raise ValueError(f"--ros-joints names {len(JOINT_NAMES)} distinct joints, not {names}")

    @property
    def joint_names(self) -> list[str]:
        return [name.strip() for name in self.joints.split(",") if name.strip()]


class Ros2Arm:
    """A ROS 2 arm's JointState, mapped onto this system's seven joints."""

    def __init__(self, config: Ros2Config, session: zenoh.Session) -> None:
        self.config = config
        self.typestore = _typestore()
        self.expected_hash = self.typestore.hash_rihs01(JOINT_STATE)
        self.key_expr = topic_key(config.domain, config.topic, JOINT_STATE, "*")
        self._own: zenoh.Session | None = None
        if config.connect:
            self._own = open_session(ZenohSettings(connect=[config.connect], connect_timeout_s=10))
        self.session = self._own or session
        self._subscriber: Any = None
        self._warned_hash = False

    def start(
        self, on_feedback: Callable[[int, list[Any]], None], on_bad: Callable[[str, str], None]
    ) -> None:
        def sample(message: zenoh.Sample) -> None:
            key = str(message.key_expr)
            type_hash = key.rpartition("/")[2]
            if type_hash != self.expected_hash and not self._warned_hash:
                self._warned_hash = True
                log.warning("%s: type hash %s, not Jazzy's %s", key, type_hash, self.expected_hash)
            try:
                stamp_ns, actuators = self.actuators(message.payload.to_bytes())
            except ValueError as error:
                on_bad(key, f"JointState: {error}")
                return
            on_feedback(stamp_ns or time.time_ns(), actuators)

        self._subscriber = self.session.declare_subscriber(self.key_expr, sample)
        log.info("reading %s as %s", self.key_expr, ", ".join(self.config.joint_names))

    def actuators(self, cdr: bytes) -> tuple[int, list[dict[str, float]]]:
        return decode_joint_state(self.typestore, cdr, self.config.joint_names)

    def close(self) -> None:
        if self._subscriber is not None:
            self._subscriber.undeclare()
        if self._own is not None:
            close_session(self._own)
