"""``handover status``: every service's status and liveliness, as a table or JSON.

Queries ``handover/{robot}/status/*`` and the liveliness tokens ``handover/{robot}/alive/*``
(``*`` robots by default), plus the recorder's ``handover/recorder/status``.
"""

import argparse
import json
import sys
from typing import Any

import zenoh

from common import keys
from common.logs import add_logging_arguments, setup_logging
from common.session import add_zenoh_arguments, open_session, settings_from_args


def collect(
    session: zenoh.Session, robot: str = "*", timeout_s: float = 2.0
) -> list[dict[str, Any]]:
    """One row per service that answered or holds a liveliness token."""
    rows: dict[tuple[str, str], dict[str, Any]] = {}
    alive_exprs = [f"{keys.ROOT}/{robot}/alive/*", keys.RECORDER_ALIVE]
    for expr in alive_exprs:
        for reply in session.liveliness().get(expr, timeout=timeout_s):
            if reply.ok is None:
                continue
            parts = str(reply.ok.key_expr).split("/")
            robot_id, service = (
                ("-", "recorder") if parts[1] == "recorder" else (parts[1], parts[3])
            )
            rows.setdefault((robot_id, service), {"robot": robot_id, "service": service})[
                "alive"
            ] = True
    for expr in (f"{keys.ROOT}/{robot}/status/*", keys.RECORDER_STATUS):
        for reply in session.get(expr, timeout=timeout_s):
            if reply.ok is None:
                continue
            parts = str(reply.ok.key_expr).split("/")
            robot_id = "-" if parts[1] == "recorder" else parts[1]
            try:
                body = json.loads(reply.ok.payload.to_bytes())
            except ValueError:
                body = {"last_error": "status reply is not JSON"}
            service = body.get("service", parts[-1])
            row = rows.setdefault((robot_id, service), {"robot": robot_id, "service": service})
            row.update(body)
    for row in rows.values():
        row.setdefault("alive", False)
    return sorted(rows.values(), key=lambda r: (r["robot"], r["service"]))


def render(rows: list[dict[str, Any]]) -> str:
    columns = ("robot", "service", "alive", "uptime_s", "received", "published", "rejected")
    table = [[*columns, "last_error"]]
    for row in rows:
        cells = [str(row.get(c, "?")) for c in columns]
        cells.append(str(row.get("last_error") or "")[:60])
        table.append(cells)
    widths = [max(len(r[i]) for r in table) for i in range(len(table[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in table)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="handover status", description=__doc__)
    parser.add_argument("--robot", default="*", help="one robot id (default: all)")
    parser.add_argument("--timeout", type=float, default=2.0)
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")
    add_zenoh_arguments(parser)
    add_logging_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_format, args.log_level)
    settings = settings_from_args(args)
    settings.connect_timeout_s = min(settings.connect_timeout_s, args.timeout + 3)
    try:
        session = open_session(settings)
    except ConnectionError as error:
        print(f"handover status: {error}", file=sys.stderr)
        return 2
    try:
        rows = collect(session, args.robot, args.timeout)
    finally:
        session.close()
    print(json.dumps(rows, indent=2) if args.json else render(rows) if rows else "no services")
    return 0
