"""``handover replay FILE.mcap``: republish a recording with its recorded timing.

Each message goes out on its recorded key (or re-prefixed, or for another robot) with its
recorded Zenoh encoding and untouched payload, spaced by the recorded receive times divided
by ``--speed``, so a service cannot tell a replay from the live system. ``--robot NEW_ID``
rewrites both the key and the payload's ``robot`` field. A file that was never finished
(a killed recorder) is replayed up to its last complete chunk.
"""

import logging
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import msgpack
import zenoh

from common import keys
from common.logs import add_logging_arguments, setup_logging
from common.mcap_io import RecordedMessage, read_recording, salvage_recording
from common.process import install_stop_signals
from common.session import (
    add_zenoh_arguments,
    flush_session,
    open_session,
    settings_from_args,
)

log = logging.getLogger("handover.replay")


def remap_key(key: str, prefix: str | None, robot: str | None) -> str:
    if robot is not None and key.startswith(f"{keys.ROOT}/"):
        key = keys.with_robot(key, robot)
    if prefix is not None and key.startswith(f"{keys.ROOT}/"):
        key = prefix.rstrip("/") + key[len(keys.ROOT) :]
    return key


def remap_payload(payload: bytes, robot: str) -> bytes:
    """The payload with its ``robot`` field replaced; undecodable payloads pass unchanged."""
    try:
        body = msgpack.unpackb(payload, raw=False)
    except (ValueError, msgpack.UnpackException):
        return payload
    if not isinstance(body, dict) or "robot" not in body:
        return payload
    body["robot"] = robot
    return msgpack.packb(body, use_bin_type=True)


def recorded_messages(path: Path) -> Iterator[RecordedMessage]:
    try:
        yield from read_recording(path)
    except Exception as error:  # an unfinished file has no summary to seek by
        log.warning("%s is not a finished recording (%s); salvaging", path, error)
        salvaged = salvage_recording(path)
        log.warning("salvaged %d messages (%s)", len(salvaged.messages), salvaged.error)
        yield from salvaged.messages


class Replayer:
    def __init__(
        self,
        session: zenoh.Session,
        *,
        speed: float = 1.0,
        prefix: str | None = None,
        robot: str | None = None,
        stop: threading.Event | None = None,
    ) -> None:
        if speed <= 0:
            raise ValueError("--speed must be positive")
        self.session = session
        self.speed = speed
        self.prefix = prefix
        self.robot = keys.validate_robot_id(robot) if robot else None
        self.stop = stop or threading.Event()
        self._publishers: dict[tuple[str, str], zenoh.Publisher] = {}
        self.published = 0

    def _publisher(self, key: str, encoding: str) -> zenoh.Publisher:
        publisher = self._publishers.get((key, encoding))
        if publisher is None:
            publisher = self.session.declare_publisher(
                key,
                encoding=zenoh.Encoding(encoding) if encoding else None,
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
            self._publishers[(key, encoding)] = publisher
        return publisher

    def replay(self, messages: Iterator[RecordedMessage]) -> int:
        start_wall: float | None = None
        first_log_ns = 0
        for message in messages:
            if self.stop.is_set():
                break
            key = remap_key(message.key, self.prefix, self.robot)
            payload = message.payload
            if self.robot is not None:
                payload = remap_payload(payload, self.robot)
            publisher = self._publisher(key, message.zenoh_encoding)
            if start_wall is None:
                start_wall, first_log_ns = time.monotonic(), message.log_time_ns
            due = start_wall + (message.log_time_ns - first_log_ns) / 1e9 / self.speed
            delay = due - time.monotonic()
            if delay > 0 and self.stop.wait(delay):
                break
            publisher.put(payload)
            self.published += 1
        return self.published

    def close(self) -> None:
        """Undeclare the publishers once what they put has left this process."""
        if self._publishers and not flush_session(self.session):
            log.warning("the router did not confirm the last messages; they may be lost")
        for publisher in self._publishers.values():
            publisher.undeclare()


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="handover replay", description=__doc__)
    parser.add_argument("file", type=Path)
    parser.add_argument("--speed", type=float, default=1.0, help="time scale (2 = twice as fast)")
    parser.add_argument("--prefix", help="publish under P/… instead of handover/…")
    parser.add_argument("--robot", help="replay as this robot id (keys and payloads)")
    parser.add_argument("--key", action="append", help="replay only these recorded keys")
    parser.add_argument(
        "--settle",
        type=float,
        default=1.0,
        metavar="S",
        help="wait S seconds after connecting so subscribers are routed (default 1)",
    )
    add_zenoh_arguments(parser)
    add_logging_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_format, args.log_level)
    if not args.file.is_file():
        parser.error(f"no such file: {args.file}")
    stop = threading.Event()
    install_stop_signals(stop)
    try:
        session = open_session(settings_from_args(args), stop)
    except ConnectionError as error:
        log.error("%s", error)
        return 2
    try:
        replayer = Replayer(
            session, speed=args.speed, prefix=args.prefix, robot=args.robot, stop=stop
        )
        messages = recorded_messages(args.file)
        if args.key:
            wanted = set(args.key)
            messages = (m for m in messages if m.key in wanted)
        stop.wait(args.settle)
        started = time.monotonic()
        count = replayer.replay(messages)
        log.info("replayed %d messages in %.2f s", count, time.monotonic() - started)
        replayer.close()
    finally:
        session.close()
    return 0
