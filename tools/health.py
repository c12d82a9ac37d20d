"""``handover health SERVICE``: exit 0 when the service answers its status query, else 1.

For container healthchecks and scripts. A service is healthy when its status queryable
(``handover/{robot}/status/{service}``, the recorder's ``handover/recorder/status``)
answers within ``--timeout``; ``router`` is healthy when a client session opens on its
endpoint. ``--require KEY=VALUE`` also checks a field of the status (e.g. ``policy=fusion``).

``listener`` opens no Zenoh session: it is healthy when a socket of this machine listens
on every ``--port PORT`` (read from /proc/net/tcp and tcp6, no connection made), every
``--tcp HOST:PORT`` accepts a connection, and every ``--file PATH`` exists. It is for what
a service opens at start-up and exits without (a device's TCP link, a calibration file),
so that compose starts the service once it is there (compose.emulated.yaml's emulators).
``--port`` is the one for a server that takes one client at a time, as a serial line's
bridge does: a probe's connection would wait in its queue while the client it serves
stays, and the queue would fill. It imports nothing but the standard library (about 30 ms
of CPU, where the others import Zenoh: about 0.3 s), since a healthcheck that polls every
few seconds pays that each time.
"""

import argparse
import json
import os
import socket
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import zenoh


def check(
    session: "zenoh.Session", robot: str, service: str, timeout_s: float
) -> dict[str, Any] | None:
    from common import keys

    key = keys.RECORDER_STATUS if service == "recorder" else keys.status_key(robot, service)
    for reply in session.get(key, timeout=timeout_s):
        if reply.ok is not None:
            try:
                return json.loads(reply.ok.payload.to_bytes())
            except ValueError:
                return {"last_error": "status reply is not JSON"}
    return None


TCP_LISTEN = "0A"  # the kernel's state code for a listening socket (include/net/tcp_states.h)


def listening_ports(tables: tuple[str, ...] = ("/proc/net/tcp", "/proc/net/tcp6")) -> set[int]:
    """The TCP ports a socket of this machine (this network namespace) listens on."""
    ports = set()
    for table in tables:
        try:
            rows = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            fields = row.split()
            if len(fields) > 3 and fields[3] == TCP_LISTEN:
                ports.add(int(fields[1].rpartition(":")[2], 16))
    return ports


def listener_problems(
    tcp: list[str], files: list[str], timeout_s: float, ports: list[int] | None = None
) -> list[str]:
    """What is not there yet: each port no socket listens on, each endpoint that refuses a
    connection, each missing file."""
    problems: list[str] = []
    if ports:
        listening = listening_ports()
        problems.extend(f"port {port}: nothing listens" for port in ports if port not in listening)
    for endpoint in tcp:
        host, _, port = endpoint.rpartition(":")
        try:
            with socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout_s):
                pass
        except (OSError, ValueError) as error:
            problems.append(f"{endpoint}: {error}")
    problems.extend(f"{path}: no such file" for path in files if not Path(path).exists())
    return problems


def listener_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="handover health listener", description=__doc__)
    parser.add_argument("--port", action="append", type=int, default=[], metavar="PORT")
    parser.add_argument("--tcp", action="append", default=[], metavar="HOST:PORT")
    parser.add_argument("--file", action="append", default=[], metavar="PATH")
    parser.add_argument("--timeout", type=float, default=3.0)
    args = parser.parse_args(argv)
    if not args.port and not args.tcp and not args.file:
        parser.error("listener needs --port PORT, --tcp HOST:PORT or --file PATH")
    problems = listener_problems(args.tcp, args.file, args.timeout, args.port)
    for problem in problems:
        print(f"unhealthy: {problem}", file=sys.stderr)
    if not problems:
        print("healthy: listening")
    return 1 if problems else 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["listener"]:
        return listener_main(argv[1:])
    from common import keys
    from common.session import add_zenoh_arguments, open_session, settings_from_args

    parser = argparse.ArgumentParser(prog="handover health", description=__doc__)
    parser.add_argument("service", help="a service name, recorder, router, or listener")
    parser.add_argument("--robot", default=None, help="robot id (HANDOVER_ROBOT; default gen3)")
    parser.add_argument("--timeout", type=float, default=3.0)
    parser.add_argument("--require", action="append", default=[], metavar="KEY=VALUE")
    add_zenoh_arguments(parser)
    args = parser.parse_args(argv)
    robot = args.robot or os.environ.get("HANDOVER_ROBOT", keys.DEFAULT_ROBOT)
    settings = settings_from_args(args)
    settings.connect_timeout_s = min(settings.connect_timeout_s, args.timeout)
    try:
        session = open_session(settings)
    except ConnectionError as error:
        print(f"unhealthy: {error}", file=sys.stderr)
        return 1
    try:
        if args.service == "router":
            print("healthy: the router accepted a session")
            return 0
        status = check(session, robot, args.service, args.timeout)
    finally:
        session.close()
    if status is None:
        print(f"unhealthy: {args.service} did not answer its status query", file=sys.stderr)
        return 1
    for requirement in args.require:
        name, _, wanted = requirement.partition("=")
        if str(status.get(name)) != wanted:
            print(f"unhealthy: {name} is {status.get(name)!r}, not {wanted!r}", file=sys.stderr)
            return 1
    print(f"healthy: {args.service} answered")
    return 0
