"""The process edge every handover program shares: stop signals and the command line.

SIGTERM and SIGINT set a stop event (a second signal exits at once), and the main thread
waits on it in short slices so that the signal is acted on; every service takes the same
``--robot``, Zenoh and logging flags.
"""

import argparse
import os
import signal
import threading
import time
from collections.abc import Sequence

from common import keys
from common.logs import add_logging_arguments, setup_logging
from common.session import ZenohSettings, add_zenoh_arguments, settings_from_args

# The main thread's longest uninterrupted wait: how late a stop signal can be acted on.
STOP_POLL_S = 0.2


def install_stop_signals(stop: threading.Event) -> None:
    """SIGTERM and SIGINT set ``stop``; a second signal exits at once.

    The main thread must then wait with :func:`wait_for_stop`, never an untimed wait.
    """

    def handler(signum: int, _frame: object) -> None:
        if stop.is_set():
            os._exit(128 + signum)
        stop.set()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


def wait_for_stop(stop: threading.Event, timeout_s: float | None = None) -> bool:
    """Block the main thread until ``stop`` is set or ``timeout_s`` passes; True if set.

    The wait is cut into slices of :data:`STOP_POLL_S`. The kernel may hand a SIGTERM sent
    to the process to any of its threads, Zenoh's included. CPython then runs the Python
    handler only when the main thread next comes back to the interpreter, which a lock wait
    without a timeout never does: such a process ignores SIGTERM for good.
    """
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    while not stop.is_set():
        left = STOP_POLL_S if deadline is None else min(STOP_POLL_S, deadline - time.monotonic())
        if left <= 0:
            return False
        stop.wait(left)
    return True


def service_argument_parser(name: str, description: str | None) -> argparse.ArgumentParser:
    """Flags every service shares: ``--robot``, Zenoh and logging."""
    parser = argparse.ArgumentParser(prog=f"handover {name}", description=description)
    parser.add_argument(
        "--robot",
        default=os.environ.get("HANDOVER_ROBOT", keys.DEFAULT_ROBOT),
        help="robot id, or several comma separated (HANDOVER_ROBOT; default gen3)",
    )
    add_zenoh_arguments(parser)
    add_logging_arguments(parser)
    return parser


def parse_service_arguments(
    parser: argparse.ArgumentParser, argv: Sequence[str] | None
) -> tuple[argparse.Namespace, list[str], ZenohSettings]:
    args = parser.parse_args(argv)
    setup_logging(args.log_format, args.log_level)
    robots = [robot.strip() for robot in args.robot.split(",") if robot.strip()]
    try:
        for robot in robots:
            keys.validate_robot_id(robot)
        settings = settings_from_args(args)
    except ValueError as error:
        parser.error(str(error))
    return args, robots, settings
