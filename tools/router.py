"""``handover router``: Zenoh itself in router mode, the hub every service connects to.

No relay of ours sits in between: this opens a Zenoh session with ``mode: router`` on the
given endpoints (default ``tcp/0.0.0.0:7447``), multicast scouting off. ``--connect`` links
it to other routers (one router per site, see the README). A ``--zenoh-config`` file is the
base configuration, for TLS and access control.
"""

import logging
import threading

from common.logs import add_logging_arguments, setup_logging
from common.process import install_stop_signals, wait_for_stop
from common.session import (
    add_zenoh_arguments,
    close_session,
    exit_unless_closed,
    open_session,
    settings_from_args,
)

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"
log = logging.getLogger("handover.router")


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="handover router", description=__doc__)
    add_zenoh_arguments(parser, default_mode="router")
    add_logging_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_format, args.log_level)
    settings = settings_from_args(args)
    if settings.mode != "router":
        parser.error("the router runs in router mode")
    if not settings.listen and not settings.config_file:
        settings.listen = [DEFAULT_LISTEN]
    stop = threading.Event()
    install_stop_signals(stop)
    try:
        session = open_session(settings, stop)
    except ConnectionError as error:
        log.error("%s", error)
        return 2
    log.info("router %s up (%s)", session.info.zid(), settings.describe())
    wait_for_stop(stop)
    closed = close_session(session)
    log.info("router stopped")
    exit_unless_closed(closed)
    return 0
