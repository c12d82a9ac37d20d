import argparse
import json
import threading
import time

import zenoh

from common.session import (
    DEFAULT_ENDPOINT,
    ZenohSettings,
    add_zenoh_arguments,
    close_session,
    flush_session,
    open_session,
    settings_from_args,
)
from tests.conftest import wait_for


def _parse(argv: list[str], env: dict[str, str]) -> dict:
    parser = argparse.ArgumentParser()
    add_zenoh_arguments(parser)
    settings = settings_from_args(parser.parse_args(argv), env)
    config = settings.to_config()
    return {
        "settings": settings,
        "mode": json.loads(config.get_json("mode")),
        "connect": json.loads(config.get_json("connect/endpoints")),
        "listen": json.loads(config.get_json("listen/endpoints")),
        "multicast": json.loads(config.get_json("scouting/multicast/enabled")),
    }


def test_defaults_are_a_client_of_the_local_router_without_multicast() -> None:
    parsed = _parse([], {})
    assert parsed["mode"] == "client"
    assert parsed["connect"] == [DEFAULT_ENDPOINT]
    assert parsed["multicast"] is False


def test_flags_override_environment() -> None:
    env = {"HANDOVER_CONNECT": "tcp/10.0.0.1:7447", "HANDOVER_MODE": "peer"}
    assert _parse([], env)["connect"] == ["tcp/10.0.0.1:7447"]
    assert _parse([], env)["mode"] == "peer"
    parsed = _parse(["--connect", "tcp/127.0.0.1:1,tcp/127.0.0.1:2", "--mode", "client"], env)
    assert parsed["connect"] == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]
    assert parsed["mode"] == "client"


def test_config_file_is_the_base(tmp_path) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text(
        '{ connect: { endpoints: ["tcp/127.0.0.1:9999"] }, scouting: { multicast: '
        "{ enabled: true } } }"
    )
    parsed = _parse([], {"ZENOH_CONFIG": str(path)})
    assert parsed["connect"] == ["tcp/127.0.0.1:9999"]
    assert parsed["multicast"] is False  # never multicast, whatever the file says
    parsed = _parse(["--listen", "tcp/127.0.0.1:8888"], {"ZENOH_CONFIG": str(path)})
    assert parsed["listen"] == ["tcp/127.0.0.1:8888"]


def test_a_session_closes_within_the_bound(router) -> None:
    session = open_session(ZenohSettings(connect=[router], connect_timeout_s=10))
    started = time.monotonic()
    assert close_session(session)
    assert time.monotonic() - started < 1.0


class _HungClose:
    """A session whose close does not return: what a stopping router once did (issue 8)."""

    def __init__(self) -> None:
        self.release = threading.Event()

    def close(self) -> None:
        self.release.wait(30)


def test_a_close_that_hangs_is_given_up_after_the_bound(caplog) -> None:
    hung = _HungClose()
    started = time.monotonic()
    assert not close_session(hung, timeout_s=0.3)  # type: ignore[arg-type]
    assert 0.3 <= time.monotonic() - started < 1.0
    assert "did not return within 0.3 s" in caplog.text
    hung.release.set()


def test_what_was_put_before_a_flush_survives_the_close(router) -> None:
    """A session closed right after a large put could drop it (a replay's last frame)."""
    receiver = open_session(ZenohSettings(connect=[router], connect_timeout_s=10))
    got: list[int] = []
    subscriber = receiver.declare_subscriber(
        "handover/test/flush", lambda sample: got.append(len(sample.payload.to_bytes()))
    )
    sizes = [100, 20_000, 1_000_000]
    try:
        for round_ in range(6):
            sender = open_session(ZenohSettings(connect=[router], connect_timeout_s=10))
            publisher = sender.declare_publisher(
                "handover/test/flush", congestion_control=zenoh.CongestionControl.BLOCK
            )
            wait_for(lambda: publisher.matching_status.matching, 5)  # noqa: B023
            for size in sizes:
                publisher.put(bytes(size))
            assert flush_session(sender)
            publisher.undeclare()
            sender.close()
            wait_for(lambda: len(got) >= 3 * (round_ + 1), 5)  # noqa: B023
        assert got == sizes * 6
    finally:
        subscriber.undeclare()
        receiver.close()
