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

A wrist F/T sensor's ``geometry_msgs/WrenchStamped`` (``--ros-wrench-topic``, e.g.
ros2_control's force_torque_sensor_broadcaster) is published as ``wrench`` (``Wrench/1``,
``source: ft_sensor``): turned into the base frame at the newest joint state's pose, taken to
the object's centre and its weight taken off (:mod:`.ft_sensor`), after a tare on its first
readings. The pose comes from this system's Gen3 model (``common.gen3``): another arm's F/T
readings are turned by a Gen3's kinematics, so for it ``--ros-wrench-frame base`` (a
broadcaster that gives base axes) is the only sound choice, and even then the object's
centre is a Gen3's.

No ROS 2 installation was available here: the tests publish what rmw_zenoh publishes (key,
hash, CDR, the 33-byte attachment) from a plain Zenoh session, and ``handover emulate
ros2-arm`` publishes the simulated arm so.
"""

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from common.flags import setting
from common.ros2 import stamp_ns_of, topic_key, typestore
from common.schemas import JOINT_NAMES
from common.session import ZenohSettings, close_session, open_session
from services.robot_bridge.ft_sensor import WristWrench

JOINT_STATE = "sensor_msgs/msg/JointState"
WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
WrenchHandler = Callable[[int, np.ndarray, np.ndarray], None]
log = logging.getLogger("handover.robot_bridge")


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
    return stamp_ns_of(message.header), actuators


def decode_wrench(types: Any, cdr: bytes) -> tuple[int, np.ndarray, np.ndarray]:
    """(header stamp ns, force N, moment N·m) of one CDR WrenchStamped, in its own axes."""
    try:
        message = types.deserialize_cdr(cdr, WRENCH_STAMPED)
    except Exception as error:  # rosbags raises whatever its parser meets
        raise ValueError(f"not a CDR WrenchStamped ({type(error).__name__}: {error})") from None
    force, torque = message.wrench.force, message.wrench.torque
    return (
        stamp_ns_of(message.header),
        np.array([force.x, force.y, force.z]),
        np.array([torque.x, torque.y, torque.z]),
    )


@dataclass(frozen=True)
class Ros2Config:
    domain: int = setting(0, "the ROS domain id", aliases=("--ros-domain",))
    topic: str = setting("/joint_states", "the JointState topic", aliases=("--ros-topic",))
    joints: str = setting(
        ",".join(JOINT_NAMES),
        "the arm's joint names, comma-separated, in this system's joint_1 … joint_7 order",
        aliases=("--ros-joints",),
    )
    wrench_topic: str = setting(
        "", "a wrist F/T sensor's WrenchStamped topic; empty: none", aliases=("--ros-wrench-topic",)
    )
    wrench_frame: str = setting(
        "sensor",
        "the WrenchStamped's axes: sensor (the tool frame's, turned here at the live pose) "
        "or base (a broadcaster that turned them already)",
        aliases=("--ros-wrench-frame",),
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
        if self.wrench_frame not in ("sensor", "base"):
            raise ValueError(f"--ros-wrench-frame is sensor or base, not {self.wrench_frame!r}")

    @property
    def joint_names(self) -> list[str]:
        return [name.strip() for name in self.joints.split(",") if name.strip()]


class Ros2Arm:
    """A ROS 2 arm's JointState, mapped onto this system's seven joints, and its wrist F/T
    sensor's WrenchStamped (``--ros-wrench-topic``) as the receiver's wrench at the object."""

    def __init__(self, config: Ros2Config, session: zenoh.Session) -> None:
        self.config = config
        self.typestore = typestore()
        self.key_expr = topic_key(config.domain, config.topic, JOINT_STATE, "*")
        self._own: zenoh.Session | None = None
        if config.connect:
            self._own = open_session(ZenohSettings(connect=[config.connect], connect_timeout_s=10))
        self.session = self._own or session
        self._subscribers: list[Any] = []
        self._warned: set[str] = set()
        self._position_rad: np.ndarray | None = None  # the newest joint state's, for the F/T
        self.wrist: WristWrench | None = None
        if config.wrench_topic:
            self.wrist = WristWrench(in_base=config.wrench_frame == "base")

    @property
    def has_wrench(self) -> bool:
        return self.wrist is not None

    def _check_hash(self, key: str, msgtype: str) -> None:
        type_hash = key.rpartition("/")[2]
        expected = self.typestore.hash_rihs01(msgtype)
        if type_hash != expected and msgtype not in self._warned:
            self._warned.add(msgtype)
            log.warning("%s: type hash %s, not Jazzy's %s", key, type_hash, expected)

    def start(
        self, on_feedback: Callable[[int, list[Any]], None], on_bad: Callable[[str, str], None]
    ) -> None:
        def sample(message: zenoh.Sample) -> None:
            key = str(message.key_expr)
            self._check_hash(key, JOINT_STATE)
            try:
                stamp_ns, actuators = self.actuators(message.payload.to_bytes())
            except ValueError as error:
                on_bad(key, f"JointState: {error}")
                return
            self._position_rad = np.radians([actuator["position"] for actuator in actuators])
            on_feedback(stamp_ns or time.time_ns(), actuators)

        self._subscribers.append(self.session.declare_subscriber(self.key_expr, sample))
        log.info("reading %s as %s", self.key_expr, ", ".join(self.config.joint_names))

    def start_wrench(self, on_wrench: WrenchHandler, on_bad: Callable[[str, str], None]) -> None:
        """Call ``on_wrench(stamp_ns, force, moment)`` for each reading once the bias is taken
        (the first ``TARE_SAMPLES`` readings, at the pose of the newest joint state)."""
        if self.wrist is None:
            return
        wrist = self.wrist
        key_expr = topic_key(self.config.domain, self.config.wrench_topic, WRENCH_STAMPED, "*")

        def sample(message: zenoh.Sample) -> None:
            key = str(message.key_expr)
            self._check_hash(key, WRENCH_STAMPED)
            position = self._position_rad
            if position is None:
                on_bad(key, "WrenchStamped: no joint state yet, so no pose to turn it by")
                return
            try:
                stamp_ns, force, torque = decode_wrench(self.typestore, message.payload.to_bytes())
                wrench = wrist(position, force, torque)
            except ValueError as error:
                on_bad(key, f"WrenchStamped: {error}")
                return
            if wrench is not None:
                on_wrench(stamp_ns or time.time_ns(), *wrench)

        self._subscribers.append(self.session.declare_subscriber(key_expr, sample))
        axes = self.config.wrench_frame
        log.info("reading %s (%s axes), tared on its first readings", key_expr, axes)

    def actuators(self, cdr: bytes) -> tuple[int, list[dict[str, float]]]:
        return decode_joint_state(self.typestore, cdr, self.config.joint_names)

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()
        if self._own is not None:
            close_session(self._own)
