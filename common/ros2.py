"""ROS 2 over rmw_zenoh without a ROS installation: keys, CDR and the attachment (HARDWARE.md §5).

rmw_zenoh puts a topic on ``<domain>/<name>/<DDS type>/<type hash>``, its payload CDR with
the 4-byte encapsulation header, and every sample carries a 33-byte attachment (sequence
number, source timestamp, ``0x10`` and the publisher's 16-byte GID) without which a ROS 2
subscriber drops it. rosbags' Jazzy typestore gives the types, their CDR and their RIHS01
hashes. Shared by the bridge's ROS 2 arm (which reads) and what publishes to ROS 2 (the
arm emulator of the simulated lab, the decisions' republisher).
"""

import os
import struct
import threading
import time
from functools import cache
from typing import Any

import zenoh

ATTACHMENT_GID_LENGTH = 0x10


def dds_type(msgtype: str) -> str:
    """rmw_zenoh's name of a ROS type: ``sensor_msgs/msg/JointState`` → ``…::dds_::JointState_``."""
    package, kind, name = msgtype.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def topic_key(domain: int, topic: str, msgtype: str, type_hash: str) -> str:
    return f"{domain}/{topic.strip('/')}/{dds_type(msgtype)}/{type_hash}"


@cache
def typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def attachment(seq: int, stamp_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's attachment: i64 LE sequence number (from 1), i64 LE source timestamp (ns),
    then the GID's length (16) and the GID."""
    if len(gid) != ATTACHMENT_GID_LENGTH:
        raise ValueError(f"a GID is {ATTACHMENT_GID_LENGTH} bytes, not {len(gid)}")
    return struct.pack("<qq", seq, stamp_ns) + bytes([ATTACHMENT_GID_LENGTH]) + gid


def header(stamp_ns: int, frame_id: str = "") -> Any:
    types = typestore().types
    stamp = types["builtin_interfaces/msg/Time"](
        sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000
    )
    return types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)


def stamp_ns_of(message_header: Any) -> int:
    stamp = message_header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class Ros2Publisher:
    """One ROS 2 topic as rmw_zenoh publishes it: the key with Jazzy's type hash, CDR, and
    the attachment, its sequence numbered from 1 and its GID drawn once per publisher."""

    def __init__(self, session: zenoh.Session, domain: int, topic: str, msgtype: str) -> None:
        self.msgtype = msgtype
        self.store = typestore()
        self.key = topic_key(domain, topic, msgtype, self.store.hash_rihs01(msgtype))
        self.gid = os.urandom(ATTACHMENT_GID_LENGTH)
        self._publisher = session.declare_publisher(self.key)
        self._seq = 0
        self._lock = threading.Lock()

    def put(self, message: Any) -> None:
        cdr = bytes(self.store.serialize_cdr(message, self.msgtype))
        with self._lock:  # sequence numbers in the order the samples go out
            self._seq += 1
            self._publisher.put(cdr, attachment=attachment(self._seq, time.time_ns(), self.gid))

    def close(self) -> None:
        self._publisher.undeclare()
