"""MCAP recording and reading with the project's conventions.

A recording holds every Zenoh sample as received: topic = key, message encoding
``msgpack``, the payload bytes untouched, log time = receive time, publish time = the
payload's ``stamp_ns``, sequence = its ``seq`` (mod 2³², MCAP's width). MCAP has no schema
encoding for MessagePack, so channels use schema id 0 and name the schema in their metadata
(``schema``, ``zenoh_encoding``). Chunks are ZSTD-compressed and closed at least every
``flush_interval_s``, so a killed recorder leaves a file readable up to its last chunk.
"""

import io
import logging
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from common import __version__, schemas

MESSAGE_ENCODING = "msgpack"
PROFILE = "handover"
DEFAULT_CHUNK_SIZE = 4 * 1024 * 1024
TRIAL_METADATA = "handover.trial"
log = logging.getLogger("handover.mcap")


@dataclass(frozen=True)
class RecordedMessage:
    key: str
    payload: bytes
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    zenoh_encoding: str
    schema: str


class RecordingWriter:
    """Writes samples to an MCAP file; not thread-safe (one writer thread owns it)."""

    def __init__(
        self,
        path: str | Path,
        *,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: str = "zstd",
        flush_interval_s: float = 1.0,
        metadata: dict[str, str] | None = None,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 (owned until close)
        kinds = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE,
        }
        if compression not in kinds:
            raise ValueError(f"compression {compression!r} must be one of {sorted(kinds)}")
        self._writer = Writer(
            self._file,
            chunk_size=chunk_size,
            compression=kinds[compression],
        )
        self._writer.start(profile=PROFILE, library=f"handover {__version__}")
        self._writer.add_metadata(
            "handover.recording",
            {"version": __version__, "started_ns": str(time.time_ns()), **(metadata or {})},
        )
        self._channels: dict[tuple[str, str], int] = {}
        self._flush_interval_s = flush_interval_s
        self._last_flush = time.monotonic()
        self.messages = 0
        self.payload_bytes = 0
        self.closed = False

    def _channel(self, key: str, encoding: str, schema: str) -> int:
        channel = self._channels.get((key, encoding))
        if channel is None:
            channel = self._writer.register_channel(
                topic=key,
                message_encoding=MESSAGE_ENCODING,
                schema_id=0,
                metadata={"schema": schema, "zenoh_encoding": encoding},
            )
            self._channels[(key, encoding)] = channel
        return channel

    def write(self, key: str, payload: bytes, log_time_ns: int, encoding: str = "") -> None:
        try:
            header = schemas.decode_header(payload)
            schema, publish_ns, sequence = header.schema, header.stamp_ns, header.seq
        except schemas.SchemaError:
            # Stored all the same: a replay must reproduce what the services saw.
            schema, publish_ns, sequence = "", log_time_ns, 0
        if not encoding and schema:
            encoding = f"application/msgpack;{schema}"
        self._writer.add_message(
            channel_id=self._channel(key, encoding, schema),
            log_time=log_time_ns,
            data=payload,
            publish_time=publish_ns,
            sequence=sequence & 0xFFFFFFFF,
        )
        self.messages += 1
        self.payload_bytes += len(payload)
        if time.monotonic() - self._last_flush >= self._flush_interval_s:
            self.flush()

    def add_trial_metadata(self, **fields: object) -> None:
        """The ``handover.trial`` record: what a trial was (subject, action, trial, …)."""
        self._writer.add_metadata(
            TRIAL_METADATA, {k: "" if v is None else str(v) for k, v in fields.items()}
        )

    def flush(self) -> None:
        """Close the open chunk and push it to the file."""
        self._writer.flush()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        if self.closed:
            return
        self._writer.finish()
        self._file.close()
        self.closed = True


def _to_recorded(channel: Channel, message: Message) -> RecordedMessage:
    return RecordedMessage(
        key=channel.topic,
        payload=message.data,
        log_time_ns=message.log_time,
        publish_time_ns=message.publish_time,
        sequence=message.sequence,
        zenoh_encoding=channel.metadata.get("zenoh_encoding", ""),
        schema=channel.metadata.get("schema", ""),
    )


def read_recording(
    path: str | Path,
    keys: Iterable[str] | None = None,
    *,
    validate_crcs: bool = True,
) -> Iterator[RecordedMessage]:
    """Messages of a finished recording in log-time order, CRCs checked."""
    topics = list(keys) if keys is not None else None
    with open(path, "rb") as stream:
        reader = make_reader(stream, validate_crcs=validate_crcs)
        for _schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True):
            yield _to_recorded(channel, message)


@dataclass
class SalvageResult:
    messages: list[RecordedMessage]
    complete: bool  # the file ended with a footer
    error: str | None


def salvage_recording(path: str | Path) -> SalvageResult:
    """Read a possibly unfinished file front to back, up to its last complete chunk."""
    channels: dict[int, Channel] = {}
    messages: list[RecordedMessage] = []
    with open(path, "rb") as stream:
        reader = StreamReader(io.BufferedReader(stream), validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    messages.append(_to_recorded(channels[record.channel_id], record))
        except (McapError, EOFError, ValueError, KeyError) as error:
            return SalvageResult(messages, False, f"{type(error).__name__}: {error}")
    return SalvageResult(messages, True, None)


def read_metadata(path: str | Path, name: str = TRIAL_METADATA) -> dict[str, str] | None:
    """A metadata record of a finished recording, e.g. what trial it holds."""
    with open(path, "rb") as stream:
        for record in make_reader(stream).iter_metadata():
            if record.name == name:
                return dict(record.metadata)
    return None


def recording_summary(path: str | Path) -> dict[str, Any]:
    """Counts per topic and the time span, from the file's summary section."""
    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    if summary is None or summary.statistics is None:
        raise McapError(f"{path} has no summary (unfinished?)")
    stats = summary.statistics
    topics: dict[str, int] = {}
    for channel_id, count in stats.channel_message_counts.items():
        topic = summary.channels[channel_id].topic
        topics[topic] = topics.get(topic, 0) + count
    return {
        "messages": stats.message_count,
        "chunks": stats.chunk_count,
        "start_ns": stats.message_start_time,
        "end_ns": stats.message_end_time,
        "topics": topics,
    }
