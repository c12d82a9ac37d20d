"""``handover health SERVICE``: exit 0 when the service answers its status query, else 1.

For container healthchecks and scripts. A service is healthy when its status queryable
(``handover/{robot}/status/{service}``, the recorder's ``handover/recorder/status``)
answers within ``--timeout``; ``router`` is healthy when a client session opens on its
endpoint. ``--require KEY=VALUE`` also checks a field of the status (e.g. ``policy=fusion``).
Only Zenoh is imported, so a check costs a fraction of a second of CPU.
"""

import argparse
import json
import os
import sys
from typing import Any

import zenoh

from common import keys
from common.session import add_zenoh_arguments, open_session, settings_from_args


def check(
    session: zenoh.Session, robot: str, service: str, timeout_s: float
) -> dict[str, Any] | None:
    key = keys.RECORDER_STATUS if service == "recorder" else keys.status_key(robot, service)
    for reply in session.get(key, timeout=timeout_s):
        if reply.ok is not None:
            try:
                return json.loads(reply.ok.payload.to_bytes())
            except ValueError:
                return {"last_error": "status reply is not JSON"}
    return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="handover health", description=__doc__)
    parser.add_argument("service", help="a service name, recorder, or router")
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
