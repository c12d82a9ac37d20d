"""Any Zenoh client reads the pipeline: zenoh-cli (not ours) subscribes to a real fusion
service's decisions, and plain ``msgpack`` plus the committed JSON Schema decode them."""

import base64
import json
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import msgpack

from tests.conftest import wait_for
from tests.test_fusion_service import ALL, publish, scripted_handover, start_fusion, tokens

SCHEMAS = Path(__file__).resolve().parent.parent / "schemas"


def test_zenoh_cli_receives_decisions_that_msgpack_and_the_schema_decode(
    router, client, spawn, tmp_path
) -> None:
    start_fusion(spawn, router, client, "--policy", "fusion")
    live = tokens(client, ALL)
    out = (tmp_path / "zenoh-cli.txt").open("w")
    cli = subprocess.Popen(
        [
            str(Path(sys.executable).with_name("zenoh")),
            "--mode",
            "client",
            "--connect",
            router,
            "--cfg",
            "scouting/multicast/enabled:false",
            "subscribe",
            "-k",
            "handover/gen3/decision",
            "--decoder",
            "base64",
        ],
        stdout=out,
        stderr=subprocess.STDOUT,
    )
    try:
        time.sleep(2.0)  # the CLI's subscriber is declared
        publish(client, scripted_handover(time.time_ns()))

        def lines() -> list[str]:
            text = (tmp_path / "zenoh-cli.txt").read_text()
            return [line.strip() for line in text.splitlines() if line.strip()]

        wait_for(lambda: any(_decodes(line) for line in lines()), 10)
    finally:
        cli.terminate()
        cli.wait(10)
        out.close()
        for token in live:
            token.undeclare()
    schema = json.loads((SCHEMAS / "ReleaseDecision.schema.json").read_text())
    decisions = [d for d in map(_decodes, lines()) if d is not None]
    for decision in decisions:
        jsonschema.validate(decision, schema)
    released = [d for d in decisions if d["release"]]
    assert len(released) == 1 and released[0]["action"] == "pull" and released[0]["grasped"]
    assert released[0]["schema"] == "handover.ReleaseDecision/1" and released[0]["robot"] == "gen3"


def _decodes(line: str) -> dict | None:
    """A line of zenoh-cli's base64 output as a MessagePack map, or None."""
    try:
        value = msgpack.unpackb(base64.b64decode(line, validate=True), raw=False)
    except (ValueError, msgpack.UnpackException):
        return None
    return value if isinstance(value, dict) else None
