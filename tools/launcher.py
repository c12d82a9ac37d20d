"""``handover up``: the router and every service as separate, supervised processes.

Each child is started with the same command line that ``compose.yaml`` runs
(``handover <service> --robot ID --connect ENDPOINT``). A child that exits on its own is
restarted with a growing back-off (0.5 s doubling to 10 s, reset after 30 s of uptime).
Ctrl-C or SIGTERM stops every child with SIGTERM, then SIGKILL after a grace period.
"""

import argparse
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field

from common.keys import DEFAULT_ROBOT
from common.logs import add_logging_arguments, setup_logging
from common.process import install_stop_signals
from tools.cli import SERVICES

log = logging.getLogger("handover.up")
GRACE_S = 5.0


@dataclass
class Child:
    name: str
    argv: list[str]
    process: subprocess.Popen[bytes] | None = None
    started_at: float = 0.0
    restarts: int = 0
    backoff_s: float = 0.5
    next_start: float = 0.0
    env: dict[str, str] = field(default_factory=dict)

    def start(self) -> None:
        self.process = subprocess.Popen(self.argv, env={**os.environ, **self.env})
        self.started_at = time.monotonic()
        log.info("started %-18s pid %d: %s", self.name, self.process.pid, " ".join(self.argv))


def free_port() -> int:
    """A TCP port free on loopback now (for a router this process starts)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def handover_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "tools.cli", *args]


def plan_children(
    robot: str,
    listen: str,
    connect: str,
    *,
    router: bool = True,
    services: list[str] | None = None,
    record_dir: str | None = None,
    record_keys: list[str] | None = None,
    extra: dict[str, list[str]] | None = None,
) -> list[Child]:
    """The children to run, in start order."""
    children: list[Child] = []
    if router:
        children.append(Child("router", handover_command("router", "--listen", listen)))
    wanted = services if services is not None else list(SERVICES)
    for name in wanted:
        argv = handover_command(name, "--robot", robot, "--connect", connect)
        children.append(Child(name, argv + (extra or {}).get(name, [])))
    if record_dir:
        argv = handover_command("record", "--dir", record_dir, "--connect", connect)
        for key in record_keys or []:
            argv += ["--key", key]
        children.append(Child("recorder", argv + (extra or {}).get("recorder", [])))
    return children


class Supervisor:
    def __init__(self, children: list[Child], stop: threading.Event) -> None:
        self.children = children
        self.stop = stop

    def start_all(self) -> None:
        for child in self.children:
            child.start()
            if child.name == "router":
                time.sleep(0.3)  # services connect at once; spare them a retry

    def supervise(self) -> None:
        while not self.stop.wait(0.2):
            now = time.monotonic()
            for child in self.children:
                process = child.process
                if process is not None and process.poll() is None:
                    if now - child.started_at > 30:
                        child.backoff_s = 0.5
                    continue
                if process is not None:
                    log.warning(
                        "%s exited with %s; restarting in %.1f s",
                        child.name,
                        process.returncode,
                        child.backoff_s,
                    )
                    child.process = None
                    child.next_start = now + child.backoff_s
                    child.backoff_s = min(child.backoff_s * 2, 10.0)
                elif now >= child.next_start:
                    child.restarts += 1
                    child.start()

    def stop_all(self) -> None:
        """Services first, the router last: each closes its session while the router is up."""
        running = [c for c in reversed(self.children) if c.process and c.process.poll() is None]
        self._stop([c for c in running if c.name != "router"])
        self._stop([c for c in running if c.name == "router"])
        log.info("all stopped")

    @staticmethod
    def _stop(running: list[Child]) -> None:
        for child in running:
            child.process.send_signal(signal.SIGTERM)  # type: ignore[union-attr]
        deadline = time.monotonic() + GRACE_S
        for child in running:
            assert child.process is not None
            try:
                child.process.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s ignored SIGTERM; killing", child.name)
                child.process.kill()
                child.process.wait()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="handover up", description=__doc__)
    parser.add_argument("--robot", default=os.environ.get("HANDOVER_ROBOT", DEFAULT_ROBOT))
    parser.add_argument("--listen", default="tcp/127.0.0.1:7447", help="the router's endpoint")
    parser.add_argument("--connect", help="endpoint services connect to (default: --listen)")
    parser.add_argument("--no-router", action="store_true", help="use a router already running")
    parser.add_argument("--services", help="comma-separated subset of services to start")
    parser.add_argument("--record", metavar="DIR", help="also run a recorder writing to DIR")
    parser.add_argument(
        "--record-key", action="append", metavar="EXPR", help="what it records (handover/**)"
    )
    add_logging_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_format, args.log_level)
    services = args.services.split(",") if args.services else None
    unknown = [name for name in services or [] if name not in SERVICES]
    if unknown:
        parser.error(f"unknown services {unknown}; known: {', '.join(SERVICES)}")
    connect = args.connect or args.listen.replace("0.0.0.0", "127.0.0.1")
    children = plan_children(
        args.robot,
        args.listen,
        connect,
        router=not args.no_router,
        services=services,
        record_dir=args.record,
        record_keys=args.record_key,
    )
    stop = threading.Event()
    install_stop_signals(stop)
    supervisor = Supervisor(children, stop)
    supervisor.start_all()
    log.info(
        "up: %s on %s; `handover status --connect %s` shows them; Ctrl-C stops",
        ", ".join(c.name for c in children),
        connect,
        connect,
    )
    try:
        supervisor.supervise()
    finally:
        supervisor.stop_all()
    return 0
