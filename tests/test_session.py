import argparse
import json

from common.session import DEFAULT_ENDPOINT, add_zenoh_arguments, settings_from_args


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
