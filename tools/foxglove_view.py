"""Foxglove: the pipeline live in a browser, and recordings Foxglove opens.

``handover foxglove [--robot ID] [--port 8765]`` subscribes ``handover/{robot}/**`` and
serves it as a Foxglove WebSocket (foxglove-sdk): open Foxglove, connect to
``ws://HOST:8765``. ``handover export FILE.mcap --foxglove OUT.mcap`` rewrites a recording
for Foxglove, which decodes JSON but not MessagePack.

Both show every message as JSON with its JSON Schema (the committed ``schemas/`` ones), on
a channel named by its key. Images are also given in Foxglove's own schemas, so its Image
panel shows them: ``camera/color`` and ``fingertips/debug`` as ``foxglove.CompressedImage``,
``camera/depth`` as ``foxglove.RawImage``. JSON has no NaN: a non-finite number (a
fingertip without depth) is written as null. Undecodable samples are counted and left out.
"""

import argparse
import base64
import json
import logging
import math
import sys
import threading
from pathlib import Path
from typing import Any

import msgspec
from mcap.exceptions import McapError

from common import keys, schemas
from common.mcap_io import read_recording

log = logging.getLogger("handover.foxglove")

_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
}
# Foxglove's message schemas (docs.foxglove.dev/docs/visualization/message-schemas), as JSON.
FOXGLOVE_SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.CompressedImage": {
        "title": "foxglove.CompressedImage",
        "description": "A compressed image",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "data": {"type": "string", "contentEncoding": "base64"},
            "format": {"type": "string"},
        },
    },
    "foxglove.RawImage": {
        "title": "foxglove.RawImage",
        "description": "A raw image",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "width": {"type": "integer", "minimum": 0},
            "height": {"type": "integer", "minimum": 0},
            "encoding": {"type": "string"},
            "step": {"type": "integer", "minimum": 0},
            "data": {"type": "string", "contentEncoding": "base64"},
        },
    },
}
CAMERA_FRAME = "wrist_camera"


def _finite(value: Any) -> Any:
    """JSON has no NaN or infinity: such numbers (a fingertip without depth) become null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, list):
        return [_finite(v) for v in value]
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    return value


def _time(stamp_ns: int) -> dict[str, int]:
    return {"sec": stamp_ns // 1_000_000_000, "nsec": stamp_ns % 1_000_000_000}


class Converter:
    """Samples (key, MessagePack) → (topic, schema name, JSON Schema, JSON message)."""

    def __init__(self) -> None:
        self.own_schemas = {
            schemas.schema_name(t): schema
            for t, schema in zip(
                schemas.MESSAGE_TYPES, schemas.json_schemas().values(), strict=True
            )
        }
        self.rejected = 0
        self.converted = 0

    def convert(self, key: str, payload: bytes) -> list[tuple[str, str, dict, dict]]:
        try:
            message = schemas.decode(payload)
        except schemas.SchemaError:
            self.rejected += 1
            return []
        name = schemas.schema_name(type(message))
        as_json = _finite(msgspec.to_builtins(message))  # bytes become base64 strings
        out = [(key, name, self.own_schemas[name], as_json)]
        if isinstance(message, schemas.CompressedImage):
            image = {
                "timestamp": _time(message.stamp_ns),
                "frame_id": CAMERA_FRAME,
                "data": base64.b64encode(message.data).decode(),
                "format": message.format,
            }
            out.append((f"{key}/foxglove", *self._foxglove("foxglove.CompressedImage", image)))
        elif isinstance(message, schemas.DepthImage):
            image = {
                "timestamp": _time(message.stamp_ns),
                "frame_id": CAMERA_FRAME,
                "width": message.width,
                "height": message.height,
                "encoding": "16UC1",
                "step": 2 * message.width,
                "data": base64.b64encode(message.data).decode(),
            }
            out.append((f"{key}/foxglove", *self._foxglove("foxglove.RawImage", image)))
        self.converted += 1
        return out

    @staticmethod
    def _foxglove(name: str, message: dict) -> tuple[str, dict, dict]:
        return name, FOXGLOVE_SCHEMAS[name], message


def export(source: Path, target: Path, compression: str = "zstd") -> dict[str, int]:
    """Rewrite a recording as JSON channels with JSON Schemas; return counts."""
    from mcap.writer import CompressionType, Writer

    converter = Converter()
    kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
    target.parent.mkdir(parents=True, exist_ok=True)
    written = 0
    with open(target, "wb") as stream:
        writer = Writer(stream, compression=kinds[compression])
        writer.start(profile="", library="handover export --foxglove")
        schema_ids: dict[str, int] = {}
        channel_ids: dict[str, int] = {}
        for message in read_recording(source):
            for topic, name, schema, body in converter.convert(message.key, message.payload):
                if name not in schema_ids:
                    data = json.dumps(schema).encode()
                    schema_ids[name] = writer.register_schema(name, "jsonschema", data)
                if topic not in channel_ids:
                    channel_ids[topic] = writer.register_channel(
                        topic, "json", schema_ids[name], metadata={"zenoh_key": message.key}
                    )
                writer.add_message(
                    channel_ids[topic],
                    log_time=message.log_time_ns,
                    publish_time=message.publish_time_ns,
                    data=json.dumps(body, separators=(",", ":"), allow_nan=False).encode(),
                    sequence=message.sequence,
                )
                written += 1
        writer.finish()
    return {"messages": written, "channels": len(channel_ids), "rejected": converter.rejected}


def serve(args: argparse.Namespace) -> int:
    import foxglove

    from common.process import install_stop_signals, wait_for_stop
    from common.session import (
        close_session,
        exit_unless_closed,
        open_session,
        settings_from_args,
    )

    stop = threading.Event()
    install_stop_signals(stop)
    converter = Converter()
    channels: dict[str, foxglove.Channel] = {}
    lock = threading.Lock()
    server = foxglove.start_server(name="handover", host=args.host, port=args.port)

    def on_sample(sample: Any) -> None:
        key = str(sample.key_expr)
        for topic, _name, schema, body in converter.convert(key, sample.payload.to_bytes()):
            with lock:
                channel = channels.get(topic)
                if channel is None:
                    channel = channels[topic] = foxglove.Channel(topic, schema=schema)
            stamp = body.get("stamp_ns")
            if stamp is None:
                stamp = body["timestamp"]["sec"] * 1_000_000_000 + body["timestamp"]["nsec"]
            channel.log(body, log_time=int(stamp))

    try:
        session = open_session(settings_from_args(args), stop)
    except ConnectionError as error:
        log.error("%s", error)
        server.stop()
        return 2
    robot = keys.validate_robot_id(args.robot) if args.robot != "*" else "*"
    subscriber = session.declare_subscriber(f"{keys.ROOT}/{robot}/**", on_sample)
    log.info(
        "Foxglove WebSocket on ws://%s:%d for %s/%s/**", args.host, args.port, keys.ROOT, robot
    )
    wait_for_stop(stop)
    subscriber.undeclare()
    closed = close_session(session)
    server.stop()
    log.info("stopped: %d converted, %d rejected", converter.converted, converter.rejected)
    exit_unless_closed(closed)
    return 0


def main(argv: list[str] | None = None) -> int:
    from common.logs import add_logging_arguments, setup_logging
    from common.session import add_zenoh_arguments

    parser = argparse.ArgumentParser(prog="handover foxglove", description=__doc__)
    parser.add_argument("--robot", default="*", help="one robot id (default: all)")
    parser.add_argument("--host", default="127.0.0.1", help="the WebSocket's address")
    parser.add_argument("--port", type=int, default=8765)
    add_zenoh_arguments(parser)
    add_logging_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_format, args.log_level)
    return serve(args)


def export_main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="handover export", description=__doc__)
    parser.add_argument("source", type=Path, help="a recording (handover record)")
    parser.add_argument("--foxglove", type=Path, required=True, metavar="OUT.mcap")
    parser.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd")
    args = parser.parse_args(argv)
    if args.foxglove.resolve() == args.source.resolve():
        parser.error("the output must be another file")
    try:
        counts = export(args.source, args.foxglove, args.compression)
    except (OSError, ValueError, McapError) as error:
        print(f"handover export: {error}", file=sys.stderr)
        return 2
    print(
        f"{counts['messages']} messages on {counts['channels']} channels → {args.foxglove}"
        f" ({counts['rejected']} undecodable left out)"
    )
    return 0
