"""The Zenoh key space of PROTOCOL.md: builders, parsers and the schema of every topic.

Everything of one robot lives under ``handover/{robot}/``. The segment ``recorder`` is
reserved for the recorder's own queryables (``handover/recorder/{start,stop,status}``), so it
is not a valid robot id.
"""

import functools
import re
from dataclasses import dataclass

from common import schemas

ROOT = "handover"
DEFAULT_ROBOT = "gen3"
RESERVED_ROBOT_IDS = frozenset({"recorder"})
_ROBOT_ID = re.compile(r"[a-z0-9_-]{1,64}")

# topic (the part after handover/{robot}/) → payload schema
TOPICS: dict[str, type[schemas.Message]] = {
    "joint_states": schemas.JointState,
    "camera/color": schemas.CompressedImage,
    "camera/depth": schemas.DepthImage,
    "camera/info": schemas.CameraInfo,
    "tactile": schemas.Tactile,
    "gripper/state": schemas.GripperState,
    "gripper/command": schemas.GripperCommand,
    "torque/window": schemas.TorqueWindow,
    "action": schemas.ActionEstimate,
    "fingertips": schemas.FingertipDetections,
    # Not in PROTOCOL.md: the detector's optional debug view (its boxes drawn on the frame).
    "fingertips/debug": schemas.CompressedImage,
    "decision": schemas.ReleaseDecision,
    # Not in PROTOCOL.md (issue 16): a wrist force/torque sensor's wrench at the object, for
    # arms without joint torque sensors (the thesis's §5.1); torque_classifier --wrench-topic.
    "wrench": schemas.Wrench,
    "sim/truth": schemas.GroundTruth,
}

RECORDER_PREFIX = f"{ROOT}/recorder"
RECORDER_START = f"{RECORDER_PREFIX}/start"
RECORDER_STOP = f"{RECORDER_PREFIX}/stop"
RECORDER_STATUS = f"{RECORDER_PREFIX}/status"
RECORDER_ALIVE = f"{RECORDER_PREFIX}/alive"


class KeySpaceError(ValueError):
    """A key or robot id outside PROTOCOL.md's key space."""


def validate_robot_id(robot: str) -> str:
    if not _ROBOT_ID.fullmatch(robot):
        raise KeySpaceError(f"robot id {robot!r} must be 1-64 characters of [a-z0-9_-]")
    if robot in RESERVED_ROBOT_IDS:
        raise KeySpaceError(f"robot id {robot!r} is reserved")
    return robot


def validate_service_name(service: str) -> str:
    if not _ROBOT_ID.fullmatch(service):
        raise KeySpaceError(f"service name {service!r} must be 1-64 characters of [a-z0-9_-]")
    return service


def topic_key(robot: str, topic: str) -> str:
    if topic not in TOPICS:
        raise KeySpaceError(f"unknown topic {topic!r}; known: {', '.join(TOPICS)}")
    return f"{ROOT}/{validate_robot_id(robot)}/{topic}"


def status_key(robot: str, service: str) -> str:
    return f"{ROOT}/{validate_robot_id(robot)}/status/{validate_service_name(service)}"


def alive_key(robot: str, service: str) -> str:
    return f"{ROOT}/{validate_robot_id(robot)}/alive/{validate_service_name(service)}"


def robot_prefix(robot: str) -> str:
    return f"{ROOT}/{validate_robot_id(robot)}"


ALL_STATUS = f"{ROOT}/*/status/*"
ALL_ALIVE = f"{ROOT}/*/alive/*"


@dataclass(frozen=True)
class ParsedKey:
    robot: str
    kind: str  # "topic", "status" or "alive"
    name: str  # the topic, or the service

    @property
    def schema(self) -> type[schemas.Message] | None:
        return TOPICS.get(self.name) if self.kind == "topic" else None


def parse_key(key: str) -> ParsedKey:
    """Split ``handover/{robot}/…`` into robot, kind and topic or service."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise KeySpaceError(f"{key!r} is not under {ROOT}/{{robot}}/")
    robot = validate_robot_id(parts[1])
    rest = "/".join(parts[2:])
    if len(parts) == 4 and parts[2] in ("status", "alive"):
        return ParsedKey(robot, parts[2], validate_service_name(parts[3]))
    if rest in TOPICS:
        return ParsedKey(robot, "topic", rest)
    raise KeySpaceError(f"{key!r}: unknown topic {rest!r}")


@functools.lru_cache(maxsize=8192)
def schema_for_key(key: str) -> type[schemas.Message] | None:
    """The schema a key carries, or None for keys outside the topic table (remembered for
    the keys last seen: a service asks it for every sample of every robot it serves)."""
    try:
        return parse_key(key).schema
    except KeySpaceError:
        return None


def with_robot(key: str, robot: str) -> str:
    """The same key for another robot."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise KeySpaceError(f"{key!r} is not under {ROOT}/{{robot}}/")
    parts[1] = validate_robot_id(robot)
    return "/".join(parts)
