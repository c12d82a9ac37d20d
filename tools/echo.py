"""``handover echo KEY_EXPR``: print each message on a key expression as one JSON line.

Payloads are decoded and validated with the project's schemas; binary fields are shown as
their length, invalid payloads as the reason they were refused.
"""

import argparse
import json
import sys
import threading
from typing import Any

import msgspec
import zenoh

from common import keys, schemas
from common.logs import add_logging_arguments, setup_logging
from common.process import install_stop_signals, wait_for_stop
from common.session import (
    add_zenoh_arguments,
    close_session,
    exit_unless_closed,
    open_session,
    settings_from_args,
)


def render(key: str, payload: bytes) -> dict[str, Any]:
    try:
        message = schemas.decode(payload, keys.schema_for_key(key))
    except schemas.SchemaError as error:
        return {"key": key, "rejected": error.category, "reason": error.reason}
    body = msgspec.to_builtins(message)
    for name, value in list(body.items()):
        if isinstance(value, bytes | str) and name == "data":
            body[name] = f"<{len(getattr(message, name))} bytes>"
    return {"key": key, **body}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="handover echo", description=__doc__)
    parser.add_argument("key_expr", nargs="?", default="handover/**")
    parser.add_argument("--count", type=int, default=0, help="exit after N messages")
    add_zenoh_arguments(parser)
    add_logging_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_format, args.log_level)
    stop = threading.Event()
    install_stop_signals(stop)
    try:
        session = open_session(settings_from_args(args), stop)
    except ConnectionError as error:
        print(f"handover echo: {error}", file=sys.stderr)
        return 2
    seen = 0
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        nonlocal seen
        line = json.dumps(render(str(sample.key_expr), sample.payload.to_bytes()), default=str)
        with lock:
            if args.count and seen >= args.count:
                return
            print(line, flush=True)
            seen += 1
            if args.count and seen >= args.count:
                stop.set()

    subscriber = session.declare_subscriber(args.key_expr, on_sample)
    wait_for_stop(stop)
    subscriber.undeclare()
    exit_unless_closed(close_session(session))
    return 0
