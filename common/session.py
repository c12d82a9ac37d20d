"""Zenoh session configuration from flags and environment.

Precedence, highest first: command-line flags, environment variables, the ``ZENOH_CONFIG``
file (``--zenoh-config``), these defaults: client mode connecting to ``tcp/127.0.0.1:7447``,
multicast scouting off (tests and labs never depend on multicast).

| flag | environment | meaning |
|---|---|---|
| ``--connect E[,E…]`` | ``HANDOVER_CONNECT`` | endpoints to connect to |
| ``--listen E[,E…]`` | ``HANDOVER_LISTEN`` | endpoints to listen on |
| ``--mode M`` | ``HANDOVER_MODE`` | ``client`` (default), ``peer`` or ``router`` |
| ``--zenoh-config F`` | ``ZENOH_CONFIG`` | a Zenoh JSON5 configuration file as the base |
| ``--connect-timeout S`` | ``HANDOVER_CONNECT_TIMEOUT`` | how long to wait for a router (60 s) |
"""

import argparse
import json
import logging
import os
import threading
import time
from dataclasses import dataclass, field

import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
# How long a stopping process lets Zenoh's close take: with the 0.2 s wait for the signal,
# inside the 5 s grace that `handover up` gives before SIGKILL.
CLOSE_TIMEOUT_S = 3.0
MODES = ("client", "peer", "router")
log = logging.getLogger("handover.session")


def _split(value: str | None) -> list[str]:
    return [part.strip() for part in (value or "").split(",") if part.strip()]


@dataclass
class ZenohSettings:
    mode: str = "client"
    connect: list[str] = field(default_factory=list)
    listen: list[str] = field(default_factory=list)
    config_file: str | None = None
    connect_timeout_s: float = 60.0

    def to_config(self) -> zenoh.Config:
        config = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        config.insert_json5("mode", json.dumps(self.mode))
        config.insert_json5("scouting/multicast/enabled", "false")
        connect = self.connect
        if not connect and not self.config_file and self.mode == "client":
            connect = [DEFAULT_ENDPOINT]
        if connect:
            config.insert_json5("connect/endpoints", json.dumps(connect))
        if self.listen:
            config.insert_json5("listen/endpoints", json.dumps(self.listen))
        return config

    def describe(self) -> str:
        parts = [self.mode]
        if self.connect or self.mode == "client":
            parts.append("connect " + ",".join(self.connect or [DEFAULT_ENDPOINT]))
        if self.listen:
            parts.append("listen " + ",".join(self.listen))
        if self.config_file:
            parts.append(f"config {self.config_file}")
        return ", ".join(parts)


def add_zenoh_arguments(parser: argparse.ArgumentParser, default_mode: str = "client") -> None:
    group = parser.add_argument_group("zenoh")
    group.add_argument("--connect", help=f"endpoints to connect to (default {DEFAULT_ENDPOINT})")
    group.add_argument("--listen", help="endpoints to listen on, comma separated")
    group.add_argument("--mode", choices=MODES, default=None, help=f"default {default_mode}")
    group.add_argument("--zenoh-config", help="Zenoh JSON5 configuration file (ZENOH_CONFIG)")
    group.add_argument("--connect-timeout", type=float, default=None, metavar="S")
    parser.set_defaults(_default_mode=default_mode)


def settings_from_args(
    args: argparse.Namespace, env: dict[str, str] | None = None
) -> ZenohSettings:
    env = dict(os.environ) if env is None else env
    mode = args.mode or env.get("HANDOVER_MODE") or getattr(args, "_default_mode", "client")
    if mode not in MODES:
        raise ValueError(f"zenoh mode {mode!r} must be one of {MODES}")
    timeout = args.connect_timeout
    if timeout is None:
        timeout = float(env.get("HANDOVER_CONNECT_TIMEOUT", "60"))
    return ZenohSettings(
        mode=mode,
        connect=_split(args.connect) or _split(env.get("HANDOVER_CONNECT")),
        listen=_split(args.listen) or _split(env.get("HANDOVER_LISTEN")),
        config_file=args.zenoh_config or env.get("ZENOH_CONFIG") or None,
        connect_timeout_s=timeout,
    )


def open_session(settings: ZenohSettings, stop: threading.Event | None = None) -> zenoh.Session:
    """Open a session; in client mode, retry until a router answers or the timeout passes."""
    deadline = time.monotonic() + settings.connect_timeout_s
    warned = False
    while True:
        config = settings.to_config()
        if settings.mode == "client":
            config.insert_json5("connect/timeout_ms", '{"client": 1000}')
        try:
            return zenoh.open(config)
        except zenoh.ZError as error:
            if settings.mode != "client" or time.monotonic() > deadline:
                raise ConnectionError(
                    f"cannot open a Zenoh session ({settings.describe()}): {error}"
                ) from None
            if stop is not None and stop.is_set():
                raise ConnectionError("stopped while waiting for a Zenoh router") from None
            if not warned:
                log.warning("waiting for a Zenoh router (%s)", settings.describe())
                warned = True
            time.sleep(0.2)


def flush_session(session: zenoh.Session, timeout_s: float = 5.0) -> bool:
    """Until what ``session`` has put so far has reached its router; False on timeout.

    Zenoh has no flush, and a session closed right after a put can drop the message still
    in its queue (a replay lost its last depth frame that way). A query travels behind the
    puts on the same link and priority, so its final answer means the router holds them.
    Nothing answers the key: the router ends the query as soon as it reads it.
    """
    started = time.monotonic()
    key = f"handover/_flush/{session.info.zid()}"
    try:
        for _reply in session.get(key, timeout=timeout_s):
            pass
    except zenoh.ZError as error:
        log.warning("flushing the session failed: %s", error)
        return False
    return time.monotonic() - started < timeout_s


def close_session(session: zenoh.Session, timeout_s: float = CLOSE_TIMEOUT_S) -> bool:
    """Close ``session``; False, with a warning, when Zenoh's close has not returned in time.

    Zenoh's close waits for its transports, which can outlast a stop's grace period. A
    process that must stop does not wait longer; the kernel closes its sockets when it
    exits (docs/incidents.md).
    """
    closed = threading.Event()

    def close() -> None:
        try:
            session.close()
        finally:
            closed.set()

    threading.Thread(target=close, name="zenoh-close", daemon=True).start()
    if closed.wait(timeout_s):
        return True
    log.warning("Zenoh's session close did not return within %.1f s; exiting without it", timeout_s)
    return False


def exit_unless_closed(closed: bool, code: int = 0) -> None:
    """End the process at once when its session's close hung (see :func:`close_session`).

    Interpreter shutdown could wait on the hung close again; logs are flushed first.
    """
    if not closed:
        logging.shutdown()
        os._exit(code)
