"""``handover ros2-publish``: our decisions and gripper commands as ROS 2 messages.

Subscribes ``handover/{robot}/decision`` and ``handover/{robot}/gripper/command`` (every
robot, or ``--robot``'s) and republishes each, as rmw_zenoh publishes (common/ros2.py: the
key with Jazzy's type hash, CDR, the 33-byte attachment a ROS 2 subscriber needs), on the
ROS router of ``--ros-connect`` (or on this router) in ``--ros-domain``:

- ``{namespace}/{robot}/decision``, ``std_msgs/String``: the decision as JSON, every field
  of PROTOCOL.md's ``ReleaseDecision`` (its ``schema`` tag first);
- ``{namespace}/{robot}/release``, ``std_msgs/Bool``: the decision's ``release``, for a ROS
  node that only needs to know when to let go;
- ``{namespace}/{robot}/gripper/command``, ``std_msgs/String``: the command as JSON.

ROS has no message for a release decision or for the SDH's grasp kinds, so the full content
travels as JSON, which any ROS 2 language reads, rather than squeezed into a message that
would drop fields. ``--ros-namespace`` is ``/handover`` by default. A robot id that is not a
valid ROS name (letters, digits and underscores, not starting with a digit) is refused and
counted, as is a payload that does not decode. On SIGTERM it prints what it republished and
refused. No ROS 2 installation was available here: the test reads the samples back with
rosbags and checks the attachment.
"""

import argparse
import re
import sys
import threading
from collections import Counter
from typing import Any

import msgspec
import zenoh

from common import schemas
from common.keys import KeySpaceError, parse_key
from common.logs import add_logging_arguments, setup_logging
from common.process import install_stop_signals, wait_for_stop
from common.ros2 import Ros2Publisher
from common.session import (
    ZenohSettings,
    add_zenoh_arguments,
    close_session,
    exit_unless_closed,
    open_session,
    settings_from_args,
)

STRING, BOOL = "std_msgs/msg/String", "std_msgs/msg/Bool"
ROS_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
# Our topics, each republished under the same name below the robot's namespace.
TOPICS: dict[str, type[schemas.Message]] = {
    "decision": schemas.ReleaseDecision,
    "gripper/command": schemas.GripperCommand,
}


class Republisher:
    """Decisions and gripper commands in, their ROS 2 messages out."""

    def __init__(self, ros: zenoh.Session, domain: int, namespace: str) -> None:
        self.ros, self.domain = ros, domain
        self.namespace = "/" + namespace.strip("/") if namespace.strip("/") else ""
        self._publishers: dict[tuple[str, str], Ros2Publisher] = {}
        self._lock = threading.Lock()
        self.republished: Counter[str] = Counter()
        self.refused: Counter[str] = Counter()

    def _publisher(self, topic: str, msgtype: str) -> Ros2Publisher:
        with self._lock:
            publisher = self._publishers.get((topic, msgtype))
            if publisher is None:
                publisher = Ros2Publisher(self.ros, self.domain, topic, msgtype)
                self._publishers[(topic, msgtype)] = publisher
            return publisher

    def handle(self, key: str, payload: bytes) -> None:
        try:
            parsed = parse_key(key)
            if parsed.name not in TOPICS:
                raise KeySpaceError(f"{key!r} is not a decision or a gripper command")
            if not ROS_NAME.match(parsed.robot):
                raise KeySpaceError(f"robot id {parsed.robot!r} is not a valid ROS name")
            message = schemas.decode(payload, TOPICS[parsed.name])
        except (KeySpaceError, schemas.SchemaError) as error:
            with self._lock:  # the two subscriptions' callbacks may run at once
                self.refused[type(error).__name__] += 1
                first = sum(self.refused.values()) == 1
            if first:
                print(f"handover ros2-publish: refused {key}: {error}", file=sys.stderr)
            return
        base = f"{self.namespace}/{parsed.robot}"
        text = self._publisher(f"{base}/{parsed.name}", STRING)
        types = text.store.types
        text.put(types[STRING](data=msgspec.json.encode(message).decode()))
        if isinstance(message, schemas.ReleaseDecision):
            self._publisher(f"{base}/release", BOOL).put(types[BOOL](data=message.release))
        with self._lock:
            self.republished[parsed.name] += 1

    def close(self) -> None:
        for publisher in self._publishers.values():
            publisher.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="handover ros2-publish", description=__doc__)
    parser.add_argument("--robot", default="*", help="one robot's, or every robot's (*)")
    parser.add_argument("--ros-domain", type=int, default=0, help="the ROS domain id (0–232)")
    parser.add_argument("--ros-namespace", default="/handover", help="the ROS topics' prefix")
    parser.add_argument("--ros-connect", default="", help="the ROS router (tcp/HOST:7447)")
    add_zenoh_arguments(parser)
    add_logging_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_format, args.log_level)
    if not 0 <= args.ros_domain <= 232:
        parser.error(f"a ROS domain id is 0–232, not {args.ros_domain}")
    stop = threading.Event()
    install_stop_signals(stop)
    try:
        session = open_session(settings_from_args(args), stop)
    except ConnectionError as error:
        print(f"handover ros2-publish: {error}", file=sys.stderr)
        return 2
    ros: Any = session
    if args.ros_connect:
        try:
            ros = open_session(ZenohSettings(connect=[args.ros_connect], connect_timeout_s=30))
        except ConnectionError as error:
            print(f"handover ros2-publish: {error}", file=sys.stderr)
            exit_unless_closed(close_session(session), 2)
            return 2
    republisher = Republisher(ros, args.ros_domain, args.ros_namespace)

    def on_sample(sample: zenoh.Sample) -> None:
        republisher.handle(str(sample.key_expr), sample.payload.to_bytes())

    subscribers = [
        session.declare_subscriber(f"handover/{args.robot}/{topic}", on_sample) for topic in TOPICS
    ]
    print(f"republishing to ROS 2 domain {args.ros_domain} under {args.ros_namespace}", flush=True)
    wait_for_stop(stop)
    for subscriber in subscribers:
        subscriber.undeclare()
    republisher.close()
    print(
        f"republished {dict(sorted(republisher.republished.items()))}, "
        f"refused {dict(sorted(republisher.refused.items()))}",
        flush=True,
    )
    if ros is not session:
        close_session(ros)
    exit_unless_closed(close_session(session))
    return 0


if __name__ == "__main__":
    sys.exit(main())
