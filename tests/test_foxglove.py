"""Foxglove: the export, read back by an independent reader (@mcap/core, from npm), and the
live WebSocket, spoken to as Foxglove does (the foxglove.sdk.v1 subprotocol)."""

import asyncio
import json
import shutil
import struct
import subprocess
import time
from pathlib import Path

import pytest

from common import keys, schemas
from common.mcap_io import RecordingWriter
from tests.conftest import free_port, wait_for
from tests.examples import examples

JS = Path(__file__).resolve().parent / "js"
TOPIC_OF = {t: topic for topic, t in keys.TOPICS.items() if topic != "fingertips/debug"}


def _recording(path: Path) -> list[schemas.Message]:
    messages = examples()
    writer = RecordingWriter(path)
    for i, message in enumerate(messages):
        key = keys.topic_key("gen3", TOPIC_OF[type(message)])
        writer.write(key, schemas.encode(message), message.stamp_ns + i, "application/msgpack")
    writer.write("handover/gen3/action", b"\xc1\xc1", messages[0].stamp_ns + 99, "")
    writer.close()
    return messages


@pytest.mark.skipif(
    shutil.which("node") is None or not (JS / "node_modules").is_dir(),
    reason="node and tests/js/node_modules (scripts/setup --dev installs them)",
)
def test_the_export_is_json_with_schemas_that_mcap_core_reads(tmp_path: Path, spawn) -> None:
    source, target = tmp_path / "session.mcap", tmp_path / "foxglove.mcap"
    messages = _recording(source)
    export = spawn("export", str(source), "--foxglove", str(target))
    assert export.popen.wait(60) == 0, export.output()
    assert "1 undecodable left out" in export.output()
    done = subprocess.run(
        ["node", str(JS / "validate-mcap.mjs"), str(target)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    summary = json.loads(done.stdout)
    channels = {c["topic"]: c for c in summary["channels"]}
    for message in messages:
        topic = keys.topic_key("gen3", TOPIC_OF[type(message)])
        channel = channels[topic]
        assert channel["messageEncoding"] == "json" and channel["schemaEncoding"] == "jsonschema"
        assert channel["schemaName"] == schemas.schema_name(type(message))
        assert summary["counts"][topic] == 1
    color = channels["handover/gen3/camera/color/foxglove"]
    assert color["schemaName"] == color["schemaTitle"] == "foxglove.CompressedImage"
    assert channels["handover/gen3/camera/depth/foxglove"]["schemaName"] == "foxglove.RawImage"
    assert summary["errors"] == [] and summary["footer"]


def test_the_live_websocket_serves_decisions_to_a_foxglove_client(router, client, spawn) -> None:
    import websockets

    port = free_port()
    server = spawn("foxglove", "--connect", router, "--port", str(port))
    decision = next(m for m in examples() if isinstance(m, schemas.ReleaseDecision))
    publisher = client.declare_publisher(keys.topic_key("gen3", "decision"))

    async def session() -> dict:
        uri = f"ws://127.0.0.1:{port}"
        async with websockets.connect(uri, subprotocols=["foxglove.sdk.v1"]) as socket:
            channel = None
            deadline = time.monotonic() + 20
            while channel is None and time.monotonic() < deadline:
                publisher.put(schemas.encode(decision))
                try:
                    frame = await asyncio.wait_for(socket.recv(), 0.5)
                except TimeoutError:
                    continue
                if isinstance(frame, str) and json.loads(frame).get("op") == "advertise":
                    for advertised in json.loads(frame)["channels"]:
                        if advertised["topic"] == "handover/gen3/decision":
                            channel = advertised
            assert channel is not None, "the decision channel was never advertised"
            subscription = {"id": 7, "channelId": channel["id"]}
            await socket.send(json.dumps({"op": "subscribe", "subscriptions": [subscription]}))
            while time.monotonic() < deadline:
                publisher.put(schemas.encode(decision))
                try:
                    frame = await asyncio.wait_for(socket.recv(), 0.5)
                except TimeoutError:
                    continue
                if isinstance(frame, bytes) and frame[0] == 1:  # message data
                    (subscription_id,) = struct.unpack_from("<I", frame, 1)
                    assert subscription_id == 7
                    return {"channel": channel, "message": json.loads(frame[13:])}
            raise AssertionError("no message data for the decision channel")

    wait_for(lambda: _accepting(port) or not server.alive(), 20)
    assert server.alive(), server.output()
    got = asyncio.run(session())
    assert got["channel"]["encoding"] == "json"
    assert json.loads(got["channel"]["schema"])["title"] == "handover.ReleaseDecision/1"
    assert got["message"]["release"] == decision.release
    assert got["message"]["reason"] == decision.reason
    publisher.undeclare()
    assert server.terminate(10) == 0


def _accepting(port: int) -> bool:
    import socket

    with socket.socket() as sock:
        return sock.connect_ex(("127.0.0.1", port)) == 0
