"""``handover record``: every sample on ``handover/**`` (or ``--key``) into an MCAP file.

Samples are stored exactly as received (see :mod:`common.mcap_io` for the layout). Invalid
payloads are stored too, so a replay reproduces what the services saw, and are counted as
``rejected`` in the recorder's status. Zenoh's threads only enqueue; one writer thread
compresses and writes, so the router is never held up by the disk.

Control, besides the command line (replies are JSON):

| key | parameters | does |
|---|---|---|
| ``handover/recorder/start`` | ``file=NAME.mcap`` (optional, in the output dir) | starts a file |
| ``handover/recorder/stop`` | – | finishes the file and answers its counts |
| ``handover/recorder/status`` | – | the status object of PROTOCOL.md plus the recording's counts |

Its liveliness token is ``handover/recorder/alive``. SIGTERM or Ctrl-C finishes the file.

Memory: glibc serves a block over its mmap threshold (128 KiB) from its own mapping, but it
raises that threshold to the size of each such block freed, up to 32 MiB; from then on
image payloads (a 640×480 depth frame is 614 KB) come from the heap, whose freed space is
kept. The recorder, which holds every payload until it is written, grew by 10–25 % in the
first minutes of a soak in the world and then stayed flat. It fixes the threshold at its
default on start (:func:`keep_large_buffers_mapped`), so such buffers are returned on free.
"""

import ctypes
import json
import queue
import re
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from common import keys
from common.mcap_io import RecordingWriter
from common.process import parse_service_arguments, service_argument_parser, wait_for_stop
from common.service import Service, query_parameters
from common.session import ZenohSettings

# Pending samples beyond this many bytes are dropped (and counted): memory must stay bounded.
MAX_PENDING_BYTES = 2 * 1024**3
_SAFE_NAME = re.compile(r"[A-Za-z0-9._-]+\.mcap")


class Recorder(Service):
    def __init__(
        self,
        settings: ZenohSettings,
        key_exprs: list[str],
        out_dir: Path,
        *,
        compression: str = "zstd",
        flush_interval_s: float = 1.0,
        autostart: Path | bool = False,
        duration_s: float | None = None,
        split_s: float | None = None,
    ) -> None:
        super().__init__("recorder", [], settings)
        if split_s is not None and split_s <= 0:
            raise ValueError("--split-minutes must be positive")
        # An MCAP file's summary (its chunk index, ~3 kB a chunk here) stays in memory until
        # the file is finished: a long recording is split so that memory stays bounded.
        self.split_s = split_s
        self._file_started = 0.0
        self._part = 0
        self.recorded_before = 0  # messages in the files already finished
        self._first_path = Path()
        self.autostart = autostart
        self.duration_s = duration_s
        self.key_exprs = key_exprs
        self.out_dir = out_dir
        self.compression = compression
        self.flush_interval_s = flush_interval_s
        self._queue: queue.SimpleQueue[tuple[str, bytes, int, str] | None] = queue.SimpleQueue()
        self._pending_bytes = 0
        self._pending_lock = threading.Lock()
        self._file_lock = threading.Lock()
        self._writer: RecordingWriter | None = None
        self._writer_thread: threading.Thread | None = None
        self.dropped = 0
        self.files_finished: list[dict[str, Any]] = []

    def status_keys(self) -> list[str]:
        return [keys.RECORDER_STATUS]

    def alive_keys(self) -> list[str]:
        return [keys.RECORDER_ALIVE]

    # ---- recording ----------------------------------------------------------------------
    def setup(self) -> None:
        self.queryable(keys.RECORDER_START, self._on_start)
        self.queryable(keys.RECORDER_STOP, self._on_stop)
        self._writer_thread = threading.Thread(target=self._write_loop, name="mcap-writer")
        self._writer_thread.start()
        for key_expr in self.key_exprs:
            self.raw_subscriber(key_expr, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        received_ns = time.time_ns()
        if self._writer is None:
            return
        payload = sample.payload.to_bytes()
        with self._pending_lock:
            if self._pending_bytes + len(payload) > MAX_PENDING_BYTES:
                self.dropped += 1
                return
            self._pending_bytes += len(payload)
        self._queue.put((str(sample.key_expr), payload, received_ns, str(sample.encoding)))

    def _write_loop(self) -> None:
        while True:
            try:
                item = self._queue.get(timeout=0.25)
            except queue.Empty:
                with self._file_lock:
                    if self._writer is not None:
                        self._writer.flush()
                continue
            if item is None:
                return
            key, payload, received_ns, encoding = item
            with self._pending_lock:
                self._pending_bytes -= len(payload)
            self.accept(key, payload)  # counts invalid payloads; the bytes are stored anyway
            with self._file_lock:
                if self._writer is not None:
                    self._writer.write(key, payload, received_ns, encoding)
            if self.split_s is not None and time.monotonic() - self._file_started >= self.split_s:
                self._split()

    def _split(self) -> None:
        """Finish the file and go on in the next part (``NAME-001.mcap``, ``-002``, …)."""
        with self._file_lock:
            writer = self._writer
            if writer is None:
                return
            # The next file first: a sample arriving while this one closes must find a
            # writer (with none, _on_sample takes it for "not recording" and lets it go).
            self._part += 1
            first = self._first_path
            path = first.with_name(f"{first.stem}-{self._part:03d}{first.suffix}")
            self._writer = self._new_writer(path)
            self._file_started = time.monotonic()
            writer.close()  # only this thread writes: its count is final
            self._note_finished(writer)
        self.log.info("split: finished %s, going on in %s", writer.path, path)

    def _new_writer(self, path: Path) -> RecordingWriter:
        return RecordingWriter(
            path,
            compression=self.compression,
            flush_interval_s=self.flush_interval_s,
            metadata={"key_exprs": ",".join(self.key_exprs), "part": str(self._part)},
        )

    def _note_finished(self, writer: RecordingWriter) -> dict[str, Any]:
        result = {
            "file": str(writer.path),
            "messages": writer.messages,
            "payload_bytes": writer.payload_bytes,
        }
        self.files_finished.append(result)
        self.recorded_before += writer.messages
        return result

    def loop(self) -> None:
        if self.autostart:
            self.start_file(path=self.autostart if isinstance(self.autostart, Path) else None)
        wait_for_stop(self.stop_event, self.duration_s)

    def start_file(self, name: str | None = None, path: Path | None = None) -> Path:
        """Start a file: ``name`` inside the output folder (from a query), or ``path``."""
        if name is not None and not _SAFE_NAME.fullmatch(name):
            raise ValueError(f"file name {name!r} must match {_SAFE_NAME.pattern}")
        if path is None:
            path = self.out_dir / (name or time.strftime("handover-%Y%m%d-%H%M%S.mcap"))
        with self._file_lock:
            if self._writer is not None:
                raise RuntimeError(f"already recording to {self._writer.path}")
            self._part, self._first_path = 0, path
            self._writer = self._new_writer(path)
            self._file_started = time.monotonic()
        self.log.info("recording %s to %s", ",".join(self.key_exprs), path)
        return path

    def stop_file(self) -> dict[str, Any]:
        """Write what is queued, then finish the file."""
        self._drain()
        with self._file_lock:
            writer, self._writer = self._writer, None
            if writer is None:
                raise RuntimeError("not recording")
            writer.close()
            result = self._note_finished(writer)
        self.log.info("finished %s: %d messages", writer.path, writer.messages)
        return result

    def _drain(self, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not self._queue.empty() and time.monotonic() < deadline:
            time.sleep(0.01)

    def teardown(self) -> None:
        self.undeclare_all()  # no new samples while the file is finished
        if self._writer is not None:
            self.stop_file()
        self._queue.put(None)
        if self._writer_thread is not None:
            self._writer_thread.join(timeout=10)

    # ---- control ------------------------------------------------------------------------
    def _reply(self, query: zenoh.Query, body: dict[str, Any]) -> None:
        query.reply(query.key_expr, json.dumps(body), encoding=zenoh.Encoding.APPLICATION_JSON)

    def _on_start(self, query: zenoh.Query) -> None:
        try:
            path = self.start_file(query_parameters(query).get("file"))
            self._reply(query, {"ok": True, "file": str(path)})
        except (RuntimeError, ValueError, OSError) as error:
            self._reply(query, {"ok": False, "error": str(error)})

    def _on_stop(self, query: zenoh.Query) -> None:
        try:
            self._reply(query, {"ok": True, **self.stop_file()})
        except (RuntimeError, OSError) as error:
            self._reply(query, {"ok": False, "error": str(error)})

    def status_extra(self) -> dict[str, Any]:
        writer = self._writer
        return {
            "recording": writer is not None,
            "file": str(writer.path) if writer else None,
            "recorded": writer.messages if writer else 0,
            "recorded_total": self.recorded_before + (writer.messages if writer else 0),
            "recorded_bytes": writer.payload_bytes if writer else 0,
            "dropped": self.dropped,
            "pending": self._queue.qsize(),
            "key_exprs": self.key_exprs,
            "files_finished": self.files_finished[-10:],
        }


M_MMAP_THRESHOLD = -3  # glibc's mallopt parameter
MMAP_THRESHOLD_BYTES = 128 * 1024  # glibc's default, kept instead of raised


def keep_large_buffers_mapped() -> bool:
    """Fix glibc's mmap threshold (see the module's docstring); False where the C library
    is not glibc (musl, macOS), which has nothing to fix or no such call."""
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES))


def main(argv: list[str] | None = None) -> int:
    keep_large_buffers_mapped()
    parser = service_argument_parser("record", __doc__.split("\n\n")[0])
    parser.add_argument("-o", "--output", type=Path, help="start recording to this file now")
    parser.add_argument("--dir", type=Path, default=None, help="folder for started files")
    parser.add_argument(
        "--key", action="append", help="key expression to record (repeatable; handover/**)"
    )
    parser.add_argument("--duration", type=float, help="stop after S seconds and exit")
    parser.add_argument(
        "--split-minutes", type=float, metavar="M", help="go on in a new file every M minutes"
    )
    parser.add_argument("--idle", action="store_true", help="wait for a start query")
    parser.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd")
    args, _robots, settings = parse_service_arguments(parser, argv)
    if args.output and args.output.suffix != ".mcap":
        parser.error("--output must end in .mcap")
    out_dir = args.dir or (args.output.parent if args.output else Path("recordings"))
    recorder = Recorder(
        settings,
        args.key or ["handover/**"],
        out_dir,
        compression=args.compression,
        autostart=False if args.idle else (args.output or True),
        duration_s=args.duration,
        split_s=args.split_minutes * 60 if args.split_minutes else None,
    )
    return recorder.run()
