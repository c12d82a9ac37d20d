"""One topic of one robot, published: its messages numbered, its undeclaring safe."""

import threading
from typing import Any

import zenoh

from common import keys, schemas
from common.counters import Counters


class TopicPublisher:
    """Publishes one topic of one robot, numbering messages with ``seq``."""

    def __init__(self, session: zenoh.Session, counters: Counters, robot: str, topic: str) -> None:
        self.key = keys.topic_key(robot, topic)
        self.robot = robot
        self.message_type = keys.TOPICS[topic]
        self._counters = counters
        self._seq = 0
        self._lock = threading.Lock()
        self._undeclared = False
        self._publisher = session.declare_publisher(
            self.key,
            encoding=zenoh.Encoding(schemas.zenoh_encoding(self.message_type)),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )

    def publish(self, **fields: Any) -> schemas.Message:
        """Build, number and send one message; ``stamp_ns`` must be given by the caller.

        After :meth:`undeclare` the message is built but not sent: a device callback that
        was already running when the service began to close (a camera frame arriving from
        the driver's own thread) ends quietly instead of raising Zenoh's "Undeclared
        publisher"."""
        with self._lock:
            message = self.message_type(robot=self.robot, seq=self._seq, **fields)
            if self._undeclared:
                return message
            self._seq += 1
            self._publisher.put(schemas.encode(message))
        self._counters.count_published()
        return message

    def undeclare(self) -> None:
        with self._lock:  # waits for a publish in flight
            if not self._undeclared:
                self._undeclared = True
                self._publisher.undeclare()
