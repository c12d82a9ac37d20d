"""The SDH's tactile pads through their DSACON32m controller, on its own link, on a thread.

Brought up as SDHLibrary does it (HARDWARE.md §2): the controller takes commands about 8 s
after power-up (it sends ``ESC[5n`` three times at about 7 s), so the acquisition is
stopped with up to ``BOOT_TRIES`` tries of ``REPLY_TIMEOUT_S`` each, the input flushed, the
controller, the sensor and each matrix queried (pad sizes are the controller's, never
assumed), then frames requested at ``fps`` (at most 30) with RLE. A thread then reads the
frames; a link that goes away, or a controller silent for ``SILENT_S``, is brought up
again. :meth:`DsaconTactile.pads` raises :class:`StaleTactileError` when there is no frame
newer than ``max_age_s``: the gripper then does nothing, so a grasp is never driven on old
pressures.

Each frame carries the controller's millisecond counter. Its stamp is that counter mapped
onto the host's clock (``time.time_ns``) by the smallest host-minus-device difference of
the last ``CLOCK_WINDOW`` frames (common/clockmap.py).
"""

import collections
import contextlib
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from common.clockmap import ClockMap
from services.gripper.dsacon import (
    ACQUISITION,
    CONTROLLER_INFO,
    FULL_FRAME,
    MATRIX_INFO,
    SENSOR_INFO,
    ControllerInfo,
    DsaconError,
    MatrixInfo,
    Packet,
    PacketReader,
    decode_ack,
    decode_controller_info,
    decode_frame,
    decode_matrix_info,
    decode_sensor_info,
    query,
    set_framerate,
    to_pads,
)
from services.gripper.links import ByteLink, LinkError, open_link
from services.gripper.sdh import PADS_SHAPE, SdhError

BOOT_TRIES = 4
REPLY_TIMEOUT_S = 3.0
SILENT_S = 1.0
RETRY_S = 0.5
CLOCK_WINDOW = 90  # 3 s of frames at 30 fps

log = logging.getLogger("handover.gripper.tactile")


class StaleTactileError(SdhError):
    """No tactile frame newer than the limit: the pads' pressures are not known."""


class DeviceClock:
    """The DSACON32m's millisecond counter (u32, wrapping) on the host's clock."""

    def __init__(self, window: int = CLOCK_WINDOW) -> None:
        self.map = ClockMap(window)
        self.last_raw: int | None = None
        self.wraps = 0

    def stamp(self, device_ms: int, received_ns: int) -> int:
        if self.last_raw is not None and device_ms < self.last_raw - (1 << 31):
            self.wraps += 1
        self.last_raw = device_ms
        return self.map.stamp((device_ms + (self.wraps << 32)) * 1_000_000, received_ns)

    def reset(self) -> None:
        """A new bring-up: the controller may have rebooted, so its counter starts afresh."""
        self.map.reset()
        self.last_raw, self.wraps = None, 0


class DsaconTactile:
    def __init__(
        self,
        spec: str,
        *,
        baudrate: int = 115200,
        fps: int = 30,
        max_age_s: float = 0.25,
        shape: tuple[int, int, int] = PADS_SHAPE,
        reply_timeout_s: float = REPLY_TIMEOUT_S,
        opener: Callable[..., ByteLink] = open_link,
        clock: Callable[[], int] = time.time_ns,
    ) -> None:
        if not 0 < fps <= 30:
            raise ValueError(f"the DSACON32m streams 1–30 frames a second, not {fps}")
        self.spec, self.baudrate, self.fps = spec, baudrate, fps
        self.max_age_ns = int(max_age_s * 1e9)
        self.shape = shape
        self.reply_timeout_s = reply_timeout_s
        self.opener, self.clock = opener, clock
        self.clock_map = DeviceClock()
        self.controller: ControllerInfo | None = None
        self.matrices: list[MatrixInfo] = []
        self.counters = {"frames": 0, "bad_frames": 0, "crc_errors": 0, "bring_ups": 0}
        self.last_error: str | None = None
        self._latest: tuple[int, int, np.ndarray] | None = None  # (stamp, received, pads)
        self._pending: collections.deque[Packet] = collections.deque()  # read, not yet taken
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="dsacon", daemon=True)
        self._thread.start()

    # -- the gripper's side

    def pads(self) -> np.ndarray:
        return self.frame()[1]

    def frame(self) -> tuple[int, np.ndarray]:
        """(stamp on the host's clock, pads) of the newest frame; StaleTactileError if too old."""
        with self._lock:
            latest = self._latest
        if latest is None:
            why = f" ({self.last_error})" if self.last_error else ""
            raise StaleTactileError(f"no tactile frame yet from the DSACON32m on {self.spec}{why}")
        stamp, received, pads = latest
        age_ns = self.clock() - received
        if age_ns > self.max_age_ns:
            why = f" ({self.last_error})" if self.last_error else ""
            raise StaleTactileError(f"the newest tactile frame is {age_ns / 1e6:.0f} ms old{why}")
        return stamp, pads.copy()

    def status(self) -> dict[str, Any]:
        return {
            "link": self.spec,
            "pads": [f"{m.cells_x}x{m.cells_y}" for m in self.matrices],
            "controller_serial": None if self.controller is None else self.controller.serial,
            "last_error": self.last_error,
            **self.counters,
        }

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=REPLY_TIMEOUT_S + 2)

    # -- the thread

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                link = self.opener(self.spec, baudrate=self.baudrate, timeout_s=0.05)
            except (LinkError, ValueError) as error:
                self._note(str(error))
                self._stop.wait(RETRY_S * 2)
                continue
            try:
                reader = self._bring_up(link)
                self._stream(link, reader)
            except (LinkError, DsaconError) as error:
                self._note(str(error))
            except Exception as error:  # a bug must not end the thread: the pads go stale
                log.exception("tactile: the link's thread failed")
                self._note(f"the tactile thread failed: {error!r}")
            finally:
                if self._stop.is_set():
                    # As SDHLibrary closes: the controller stops sending.
                    with contextlib.suppress(LinkError):
                        link.write(set_framerate(0, acquire=False))
                link.close()
            self._stop.wait(RETRY_S)

    def _note(self, error: str) -> None:
        if error != self.last_error:
            log.warning("tactile: %s", error)
        self.last_error = error

    def _bring_up(self, link: ByteLink) -> PacketReader:
        reader = PacketReader()
        self._pending.clear()
        for attempt in range(BOOT_TRIES):
            link.write(set_framerate(0, acquire=False))
            try:
                decode_ack(self._reply(link, reader, ACQUISITION))
                break
            except DsaconError:
                if attempt == BOOT_TRIES - 1 or self._stop.is_set():
                    raise DsaconError(
                        f"the DSACON32m on {self.spec} does not answer (is it powered? it takes "
                        "commands about 8 s after power-up)"
                    ) from None
        link.discard_input()
        reader = PacketReader()
        self._pending.clear()
        link.write(query(CONTROLLER_INFO))
        self.controller = decode_controller_info(self._reply(link, reader, CONTROLLER_INFO))
        link.write(query(SENSOR_INFO))
        count = decode_sensor_info(self._reply(link, reader, SENSOR_INFO))
        matrices = []
        for index in range(count):
            link.write(query(MATRIX_INFO, index))
            matrices.append(decode_matrix_info(self._reply(link, reader, MATRIX_INFO)))
        if count != self.shape[0]:
            raise DsaconError(f"the sensor reports {count} matrices; the SDH has {self.shape[0]}")
        self.matrices = matrices
        link.write(set_framerate(self.fps, rle=True, acquire=True))
        decode_ack(self._reply(link, reader, ACQUISITION))
        self.clock_map.reset()
        self.counters["bring_ups"] += 1
        self.last_error = None
        log.info(
            "tactile: DSACON32m %d on %s, pads %s, %d fps",
            self.controller.serial,
            self.spec,
            ", ".join(f"{m.cells_x}×{m.cells_y}" for m in matrices),
            self.fps,
        )
        return reader

    def _reply(self, link: ByteLink, reader: PacketReader, packet_id: int) -> Packet:
        """The next packet of ``packet_id``; frames still streaming are passed over."""
        deadline = time.monotonic() + self.reply_timeout_s
        while time.monotonic() < deadline and not self._stop.is_set():
            if not self._pending:
                self._pending.extend(self._feed(reader, link.read()))
            while self._pending:
                packet = self._pending.popleft()
                if packet.packet_id == packet_id:
                    return packet
                if packet.packet_id != FULL_FRAME:
                    raise DsaconError(
                        f"expected a reply 0x{packet_id:02x}, got 0x{packet.packet_id:02x}"
                    )
        raise DsaconError(f"no reply 0x{packet_id:02x} within {self.reply_timeout_s} s")

    def _feed(self, reader: PacketReader, data: bytes) -> list[Packet]:
        errors = reader.crc_errors
        packets = reader.feed(data)
        self.counters["crc_errors"] += reader.crc_errors - errors
        return packets

    def _stream(self, link: ByteLink, reader: PacketReader) -> None:
        cells = sum(m.cells for m in self.matrices)
        last_frame = time.monotonic()
        while not self._stop.is_set():
            if not self._pending:
                self._pending.extend(self._feed(reader, link.read()))
            received = self.clock()
            while self._pending:
                packet = self._pending.popleft()
                if packet.packet_id != FULL_FRAME:
                    continue
                try:
                    stamp_ms, texels = decode_frame(packet, cells)
                    pads = to_pads(texels, self.matrices, self.shape)
                except DsaconError as error:
                    self.counters["bad_frames"] += 1
                    self._note(f"a bad frame: {error}")
                    continue
                stamp = self.clock_map.stamp(stamp_ms, received)
                with self._lock:
                    self._latest = (stamp, received, pads)
                self.counters["frames"] += 1
                last_frame = time.monotonic()
            if time.monotonic() - last_frame > SILENT_S:
                raise DsaconError(f"no tactile frame for {SILENT_S} s: bringing it up again")
