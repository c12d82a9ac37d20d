"""Byte-level emulators of the hand's controllers, served on a pseudo-terminal or TCP.

``handover emulate sdh`` (tools/emulate.py) carries the SDH's ASCII lines (HARDWARE.md §1)
to the simulated world's interpreter (sim/hardware.py) and its replies back, CR LF and
all. ``handover emulate dsacon`` speaks the DSACON32m's binary protocol
(HARDWARE.md §2) over the pads of a source, the simulated world's in use: the gripper's
real ``--hand sdh`` path, pyserial included, then runs against it byte for byte. What it
emulates of the device, beyond the packets: the boot (no answer for ``boot_s``, then
``ESC[5n`` three times), its own millisecond clock, pads of any reported size (the world's
13 × 6 pads sampled onto them), at most 30 frames a second, and, for tests, a frame whose
CRC is spoiled every ``corrupt_every`` frames.

:func:`serve` runs an emulator on ``pty`` (a new pseudo-terminal, its device path printed and
optionally linked at a fixed path) or ``tcp:HOST:PORT`` (one client at a time; a new one
takes over, as a serial line has one end).
"""

import contextlib
import os
import pty
import select
import socket
import struct
import threading
import time
import tty
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import numpy as np

from services.gripper import dsacon

PadsSource = Callable[[], np.ndarray | None]  # → (6, rows, cols) texels, 0…4095; None: none


class Emulator(Protocol):
    def receive(self, data: bytes, now_s: float) -> bytes: ...

    def due(self, now_s: float) -> tuple[bytes, float]:
        """What to send unasked now, and when to ask again (seconds from now)."""
        ...


def resample_pads(pads: np.ndarray, cells_x: int, cells_y: int) -> np.ndarray:
    """Pads (n, rows, cols) sampled at their nearest cells onto (n, cells_y, cells_x)."""
    _, rows, cols = pads.shape
    y = np.minimum((np.arange(cells_y) + 0.5) * rows / cells_y, rows - 1).astype(int)
    x = np.minimum((np.arange(cells_x) + 0.5) * cols / cells_x, cols - 1).astype(int)
    return pads[:, y][:, :, x]


# SDHLibrary's binary command form (HARDWARE.md §1): the codes whose values HARDWARE.md
# sources, with the ASCII command each stands for.
BINARY_COMMANDS = {0x80: "v", 0x83: "pos", 0x85: "p", 0xA3: "ilim", 0xA4: "power"}
BINARY_ERROR = 1  # the status of a reply to a code this emulator does not know


class SdhLineEmulator:
    """The SDH's RS232 side: each line to ``exchange``, its reply back with CR LF.

    A blank line (SDHLibrary sends one on opening) gets no reply; nor does any line while
    ``exchange`` returns None (the world is not there), as a hand without power is silent.
    A byte of 0x80 or more starts SDHLibrary's binary form instead (``u8 code, u8 size,
    u8 count, f32[count] LE``, a CRC16 on serial): it is carried as its ASCII command and
    answered in kind (``u8 code, u8 size, u8 count, u8 status, f32[count]``, the CRC if the
    request had one). A request whose CRC does not match is dropped, as the hand drops it.
    """

    def __init__(self, exchange: Callable[[str], str | None]) -> None:
        self.exchange = exchange
        self.buffer = b""
        self.lines = 0
        self.binary = 0
        self.crc_errors = 0

    def receive(self, data: bytes, now_s: float) -> bytes:
        self.buffer += data
        out = b""
        while self.buffer:
            if self.buffer[0] >= 0x80:
                if len(self.buffer) < 2 or len(self.buffer) < 2 + self.buffer[1]:
                    break
                size = 2 + self.buffer[1]
                request, self.buffer = self.buffer[:size], self.buffer[size:]
                out += self._binary(request)
                continue
            if b"\n" not in self.buffer:
                break
            raw, self.buffer = self.buffer.split(b"\n", 1)
            line = raw.decode("ascii", "replace").strip()
            if not line:
                continue
            self.lines += 1
            reply = self.exchange(line)
            if reply is not None:
                out += reply.encode("ascii") + b"\r\n"
        return out

    def _binary(self, request: bytes) -> bytes:
        code, size = request[0], request[1]
        count = request[2] if size else 0
        with_crc = size >= 3 and (size - 1) % 4 == 2
        if with_crc:
            (crc,) = struct.unpack_from("<H", request, len(request) - 2)
            if crc != dsacon.crc16(request[:-2]):
                self.crc_errors += 1
                return b""
        if size < 1 or size - 1 - (2 if with_crc else 0) != 4 * count or count not in (0, 7):
            return self._binary_reply(code, BINARY_ERROR, [], with_crc)
        values = struct.unpack_from(f"<{count}f", request, 3)
        name = BINARY_COMMANDS.get(code)
        if name is None:
            return self._binary_reply(code, BINARY_ERROR, [], with_crc)
        self.binary += 1
        line = name + ("=" + ",".join(f"{v:.4f}" for v in values) if values else "")
        reply = self.exchange(line)
        if reply is None:
            return b""
        if reply.startswith("E") and reply[1:].isdigit():
            return self._binary_reply(code, int(reply[1:]), [], with_crc)
        answer = [float(v) for v in reply.partition("=")[2].split(",")]
        return self._binary_reply(code, 0, answer, with_crc)

    @staticmethod
    def _binary_reply(code: int, status: int, values: list[float], with_crc: bool) -> bytes:
        body = struct.pack(f"<BB{len(values)}f", len(values), status, *values)
        size = len(body) + (2 if with_crc else 0)
        reply = bytes([code, size]) + body
        return reply + (struct.pack("<H", dsacon.crc16(reply)) if with_crc else b"")

    def due(self, now_s: float) -> tuple[bytes, float]:
        return b"", 0.1


class DsaconEmulator:
    def __init__(
        self,
        pads: PadsSource,
        *,
        cells: tuple[int, int] = (6, 13),
        boot_s: float = 0.0,
        corrupt_every: int = 0,
        serial: int = 1234,
        controller_info_size: int = 18,
    ) -> None:
        self.pads, self.cells_x, self.cells_y = pads, cells[0], cells[1]
        self.boot_s, self.corrupt_every = boot_s, corrupt_every
        self.serial, self.controller_info_size = serial, controller_info_size
        self.reader = dsacon.PacketReader()
        self.started_s: float | None = None
        self.announced = False
        self.fps = 0
        self.rle = True
        self.next_frame_s: float | None = None
        self.frames_sent = 0
        self.commands: list[int] = []

    def _ms(self, now_s: float) -> int:
        assert self.started_s is not None
        return int((now_s - self.started_s) * 1000) + 5000  # its clock is not the host's

    def _booted(self, now_s: float) -> bool:
        if self.started_s is None:
            self.started_s = now_s
        return now_s - self.started_s >= self.boot_s

    def receive(self, data: bytes, now_s: float) -> bytes:
        packets = self.reader.feed(data)
        if not self._booted(now_s):
            return b""  # still booting: what came is lost, as on the device
        out = b""
        for packet in packets:
            self.commands.append(packet.packet_id)
            out += self._answer(packet, now_s)
        return out

    def _answer(self, packet: dsacon.Packet, now_s: float) -> bytes:
        ok = struct.pack("<H", 0)
        if packet.packet_id == dsacon.CONTROLLER_INFO:
            info = ok + struct.pack("<IBHBBBBIH", self.serial, 0x12, 276, 0x80, 0x10, 1, 0, 0, 0)
            return dsacon.encode(dsacon.CONTROLLER_INFO, info[: self.controller_info_size])
        if packet.packet_id == dsacon.SENSOR_INFO:
            info = ok + struct.pack("<HHBIB", 6, 0, 1, self.serial, 0)
            return dsacon.encode(dsacon.SENSOR_INFO, info)
        if packet.packet_id == dsacon.MATRIX_INFO:
            if len(packet.payload) != 1 or packet.payload[0] >= 6:
                return dsacon.encode(dsacon.MATRIX_INFO, struct.pack("<H", 17))  # index error
            info = ok + struct.pack("<ffHH", 3.4, 3.4, self.cells_x, self.cells_y)
            info += bytes(6) + bytes(2) + bytes([1]) + struct.pack("<6ff", *([0.0] * 6), 4095.0)
            return dsacon.encode(dsacon.MATRIX_INFO, info + bytes([0]))
        if packet.packet_id == dsacon.ACQUISITION:
            if len(packet.payload) != 3:
                return dsacon.encode(dsacon.ACQUISITION, struct.pack("<H", 4))
            flags, fps = struct.unpack("<BH", packet.payload)
            self.rle = bool(flags & dsacon.FLAG_RLE)
            acquire = bool(flags & dsacon.FLAG_ACQUIRE)
            reply = dsacon.encode(dsacon.ACQUISITION, ok)
            if acquire and fps == 0:
                return reply + self._frame(now_s)
            self.fps = min(fps, dsacon.MAX_FPS) if acquire else 0
            self.next_frame_s = now_s if self.fps else None
            return reply
        return b""  # the device ignores what it does not know

    def _frame(self, now_s: float) -> bytes:
        pads = self.pads()
        if pads is None:
            return b""  # nothing to sense from: the frame is not sent
        texels = resample_pads(np.asarray(pads), self.cells_x, self.cells_y)
        frame = dsacon.encode_frame(self._ms(now_s), texels.ravel(), rle=self.rle)
        self.frames_sent += 1
        if self.corrupt_every and self.frames_sent % self.corrupt_every == 0:
            frame = frame[:-1] + bytes([frame[-1] ^ 0xFF])
        return frame

    def due(self, now_s: float) -> tuple[bytes, float]:
        if self.started_s is None:
            self.started_s = now_s
        out = b""
        if not self.announced and now_s - self.started_s >= self.boot_s - 1.0 and self.boot_s:
            out += dsacon.STARTUP_MARK * 3  # what the device sends about 1 s before it is ready
            self.announced = True
        if self.next_frame_s is None:
            return out, 0.1
        if now_s >= self.next_frame_s:
            out += self._frame(now_s)
            self.next_frame_s = max(self.next_frame_s + 1.0 / self.fps, now_s - 0.1)
        return out, max(0.0, self.next_frame_s - now_s)


class Served:
    """An emulator on a pty or a TCP port, on a thread; ``path`` is what a client opens."""

    def __init__(self, emulator: Emulator, endpoint: str, link: Path | None = None) -> None:
        self.emulator, self.endpoint = emulator, endpoint
        self._stop = threading.Event()
        self._listener: socket.socket | None = None
        self._master: int | None = None
        if endpoint == "pty":
            self._master, slave = pty.openpty()
            tty.setraw(slave)  # no echo, no line discipline: bytes as a serial line has them
            os.set_blocking(self._master, False)  # with no one reading, bytes are lost
            self.path = os.ttyname(slave)
            self._slave = slave  # kept open so the pty outlives a client's close
            if link is not None:
                with contextlib.suppress(FileNotFoundError):
                    link.unlink()
                link.symlink_to(self.path)
        elif endpoint.startswith("tcp:"):
            host, _, port = endpoint[4:].rpartition(":")
            self._listener = socket.create_server((host, int(port)))
            self.path = f"tcp:{host}:{self._listener.getsockname()[1]}"
        else:
            raise ValueError(f"serve on pty or tcp:HOST:PORT, not {endpoint!r}")
        self.thread = threading.Thread(target=self._run, name="emulator", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        if self._master is not None:
            self._loop(self._master, os.read, os.write)
            return
        assert self._listener is not None
        self._listener.settimeout(0.1)
        while not self._stop.is_set():
            try:
                client, _ = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            with client:
                client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self._loop(client.fileno(), os.read, os.write)

    def _loop(
        self, fd: int, read: Callable[[int, int], bytes], write: Callable[[int, bytes], int]
    ) -> None:
        wait = 0.0
        while not self._stop.is_set():
            ready, _, _ = select.select([fd], [], [], min(wait, 0.1))
            now = time.monotonic()
            try:
                if ready:
                    data = read(fd, 65536)
                    if not data:
                        return  # the client hung up
                    out = self.emulator.receive(data, now)
                    if out:
                        write(fd, out)
                out, wait = self.emulator.due(now)
                if out:
                    write(fd, out)
            except BlockingIOError:
                continue  # a pty no one reads: the bytes are lost, as on a line
            except OSError:
                return

    def close(self) -> None:
        self._stop.set()
        if self._listener is not None:
            self._listener.close()
        self.thread.join(timeout=2)
        for fd in (self._master, getattr(self, "_slave", None)):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
