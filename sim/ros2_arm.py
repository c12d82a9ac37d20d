"""The simulated arm as a ROS 2 arm: the world's feedback as ``sensor_msgs/JointState`` on
rmw_zenoh's keys, as a Gen3 under ros2_kortex (ros2_control's joint_state_broadcaster)
publishes it.

Each ``simhw/{robot}/arm/feedback`` sample (Kortex's units: degrees in [0, 360), °/s) becomes
one JointState in ROS's (radians in (−π, π], rad/s, N·m), named ``joint_1`` … ``joint_7`` as
ros2_kortex names them (or ``names``), stamped in its header with the world's acquisition
time, at most ``rate_hz`` a second. It goes out with the key, the CDR and the 33-byte
attachment a ROS 2 subscriber needs (common/ros2.py), on the session given: the ROS
router's, or the world's own. The world's wrist F/T sensor (``wrist_wrench``, sim/lab.py)
goes out beside each as ``geometry_msgs/WrenchStamped`` on ``wrench_topic``, in the tool
frame's axes, as ros2_control's force_torque_sensor_broadcaster publishes one (its default
topic), unless ``wrench_topic`` is empty.
"""

import logging
import math
import threading
from typing import Any

import msgpack
import numpy as np
import zenoh

from common.ros2 import Ros2Publisher, header
from common.schemas import JOINT_NAMES
from sim import hardware

JOINT_STATE = "sensor_msgs/msg/JointState"
WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
WRENCH_TOPIC = "/force_torque_sensor_broadcaster/wrench"
log = logging.getLogger("handover.emulate")


def joint_state(types: Any, feedback: dict, names: list[str]) -> Any:
    """One Kortex-style feedback sample as a JointState message."""
    actuators = feedback["actuators"]
    if len(actuators) != len(names):
        raise ValueError(f"{len(actuators)} actuators for {len(names)} joint names")
    position = [math.remainder(math.radians(a["position"]), math.tau) for a in actuators]
    return types[JOINT_STATE](
        header=header(int(feedback["stamp_ns"])),
        name=list(names),
        position=np.array(position),
        velocity=np.radians([a["velocity"] for a in actuators]),
        effort=np.array([float(a["torque"]) for a in actuators]),
    )


def wrench_stamped(types: Any, stamp_ns: int, wrist: dict) -> Any:
    """The feedback's ``wrist_wrench`` as a WrenchStamped in the tool frame."""
    vector = types["geometry_msgs/msg/Vector3"]
    force, torque = (vector(*map(float, wrist[part])) for part in ("force", "torque"))
    return types[WRENCH_STAMPED](
        header=header(stamp_ns, "tool_frame"),
        wrench=types["geometry_msgs/msg/Wrench"](force=force, torque=torque),
    )


class Ros2ArmEmulator:
    """Republishes the simulated arm's feedback as a ROS 2 arm's joint states, and its wrist
    F/T sensor's readings as WrenchStamped."""

    def __init__(
        self,
        world: zenoh.Session,
        ros: zenoh.Session,
        robot: str,
        domain: int = 0,
        topic: str = "/joint_states",
        names: list[str] | None = None,
        rate_hz: float = 100.0,
        wrench_topic: str = WRENCH_TOPIC,
    ) -> None:
        if not 0 < rate_hz <= 1000:
            raise ValueError(f"the joint states' rate is (0, 1000] Hz, not {rate_hz}")
        self.names = list(names or JOINT_NAMES)
        self.period_ns = int(1e9 / rate_hz)
        self.publisher = Ros2Publisher(ros, domain, topic, JOINT_STATE)
        self.wrench_publisher = (
            Ros2Publisher(ros, domain, wrench_topic, WRENCH_STAMPED) if wrench_topic else None
        )
        self.published = 0
        self.bad = 0
        self._next_ns = 0
        self._lock = threading.Lock()
        self._subscriber = world.declare_subscriber(
            hardware.key(robot, "arm/feedback"), self._on_feedback
        )

    def _on_feedback(self, sample: zenoh.Sample) -> None:
        try:
            feedback = msgpack.unpackb(sample.payload.to_bytes())
            stamp_ns = int(feedback["stamp_ns"])
            with self._lock:
                # A world that re-anchors its clock (a new trial) starts the count again.
                if self._next_ns - self.period_ns <= stamp_ns < self._next_ns:
                    return
                self._next_ns = stamp_ns + self.period_ns
            types = self.publisher.store.types
            message = joint_state(types, feedback, self.names)
            wrist = feedback.get("wrist_wrench")
            wrench = None
            if wrist is not None and self.wrench_publisher is not None:
                wrench = wrench_stamped(types, stamp_ns, wrist)
        except (ValueError, KeyError, TypeError, msgpack.UnpackException) as error:
            self.bad += 1
            if self.bad == 1:  # one line, not a thousand a second
                log.warning("arm feedback not republished: %r", error)
            return
        self.publisher.put(message)
        if wrench is not None and self.wrench_publisher is not None:
            self.wrench_publisher.put(wrench)
        self.published += 1

    def close(self) -> None:
        self._subscriber.undeclare()
        self.publisher.close()
        if self.wrench_publisher is not None:
            self.wrench_publisher.close()
