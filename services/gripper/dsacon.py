"""The DSACON32m tactile controller's binary protocol (HARDWARE.md §2): packets, CRC, replies.

The SDH's six tactile pads are read through their own controller on a link of its own
(serial at 115200 baud, or TCP). Every packet, both ways, is::

    AA AA AA | id u8 | size u16 LE | payload | CRC u16 LE (over id, size and payload)

with no CRC when the payload is empty. The CRC is the table of the CCITT polynomial 0x1021
in its MSB-first form, but shifted right (``crc = (crc >> 8) ^ T[(crc ^ byte) & 0xFF]``),
from 0xFFFF, with no final XOR: not a textbook CRC, so it is written out here and tested
against SDHLibrary's vectors. A full frame (id 0x00) is ``u32 timestamp (ms) | u8 flags
(bit 0 RLE) | texels``: one u16 per cell, or with RLE u16 units of ``value & 0x0FFF``
repeated ``unit >> 12`` times; the cells of matrix ``m`` follow those of the matrices before
it, row by row (``y · cells_x + x``). Matrix ``2 · finger + part`` (part 0 proximal, 1
distal) is pad ``2 · finger + part`` of ``Tactile``, whose order is (proximal, distal) of
fingers 1, 2, 3: SDHLibrary's fingers 0, 1, 2 in axis order.

This module is pure (no I/O): :class:`PacketReader` reassembles packets from whatever bytes
a link delivers, and the ``decode_*`` functions check and unpack the replies.
"""

import struct
from dataclasses import dataclass

import numpy as np

PREAMBLE = b"\xaa\xaa\xaa"
FULL_FRAME = 0x00
CONTROLLER_INFO = 0x01
SENSOR_INFO = 0x02
ACQUISITION = 0x03
MATRIX_INFO = 0x0B
PACKET_IDS = frozenset({FULL_FRAME, CONTROLLER_INFO, SENSOR_INFO, ACQUISITION, MATRIX_INFO})
MAX_FPS = 30
TEXEL_MAX = 0x0FFF
RLE_RUN_MAX = 15  # a run's count is the unit's top 4 bits
FLAG_ACQUIRE = 0x80
FLAG_RLE = 0x01
# What the controller sends while it boots (about 7 s after power-up), before it takes commands.
STARTUP_MARK = b"\x1b[5n"
# SDHLibrary's sControllerInfo is 19 bytes packed, but the controller sends 18 (the last byte
# of can_id is missing); both are taken.
CONTROLLER_INFO_SIZES = (18, 19)
SENSOR_INFO_SIZE = 12
MATRIX_INFO_SIZE = 52


class DsaconError(RuntimeError):
    """The tactile controller did not answer, or answered what the protocol does not allow."""


def _crc_table() -> tuple[int, ...]:
    table = []
    for index in range(256):
        crc = index << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
        table.append(crc & 0xFFFF)
    return tuple(table)


CRC_TABLE = _crc_table()


def crc16(data: bytes, crc: int = 0xFFFF) -> int:
    for byte in data:
        crc = (crc >> 8) ^ CRC_TABLE[(crc ^ byte) & 0xFF]
    return crc


def encode(packet_id: int, payload: bytes = b"") -> bytes:
    """One packet on the wire, preamble to CRC."""
    if len(payload) > 0xFFFF:
        raise ValueError(f"a payload holds at most 65535 bytes, got {len(payload)}")
    body = struct.pack("<BH", packet_id, len(payload)) + payload
    if not payload:
        return PREAMBLE + body
    return PREAMBLE + body + struct.pack("<H", crc16(body))


def set_framerate(fps: int, rle: bool = True, acquire: bool = True) -> bytes:
    """The acquisition command: ``fps`` 0 with ``acquire`` sends one frame, 0 without stops."""
    if not 0 <= fps <= MAX_FPS:
        raise ValueError(f"the DSACON32m sends at most {MAX_FPS} frames a second, not {fps}")
    flags = (FLAG_ACQUIRE if acquire else 0) | (FLAG_RLE if rle else 0)
    return encode(ACQUISITION, struct.pack("<BH", flags, fps))


def query(packet_id: int, matrix: int | None = None) -> bytes:
    """A query of the controller's, the sensor's or (with ``matrix``) one matrix's info."""
    return encode(packet_id, b"" if matrix is None else bytes([matrix]))


@dataclass(frozen=True)
class Packet:
    packet_id: int
    payload: bytes


class PacketReader:
    """Packets out of a byte stream: anything before a preamble is skipped, a bad CRC dropped.

    ``skipped`` counts bytes that were not part of a packet (the boot's ``ESC[5n``, noise),
    ``crc_errors`` packets whose CRC did not match.
    """

    def __init__(self) -> None:
        self.buffer = bytearray()
        self.skipped = 0
        self.crc_errors = 0

    def feed(self, data: bytes) -> list[Packet]:
        self.buffer += data
        packets: list[Packet] = []
        while True:
            start = self.buffer.find(PREAMBLE)
            if start < 0:
                keep = len(self.buffer) - min(len(self.buffer), len(PREAMBLE) - 1)
                self.skipped += keep
                del self.buffer[:keep]
                return packets
            if start:
                self.skipped += start
                del self.buffer[:start]
            if len(self.buffer) < 6:
                return packets
            packet_id, size = struct.unpack_from("<BH", self.buffer, 3)
            if packet_id not in PACKET_IDS:  # a fourth 0xAA, or noise that looked like one
                self.skipped += 1
                del self.buffer[:1]
                continue
            total = 6 + size + (2 if size else 0)
            if len(self.buffer) < total:
                return packets
            body = bytes(self.buffer[3 : 6 + size])
            if size and struct.unpack_from("<H", self.buffer, 6 + size)[0] != crc16(body):
                self.crc_errors += 1
                self.skipped += 1
                del self.buffer[:1]  # look for the next preamble inside what was taken for this
                continue
            del self.buffer[:total]
            packets.append(Packet(packet_id, body[3:]))


def _check(packet: Packet, packet_id: int, sizes: tuple[int, ...], what: str) -> None:
    if packet.packet_id != packet_id:
        raise DsaconError(f"expected {what} (0x{packet_id:02x}), got 0x{packet.packet_id:02x}")
    if len(packet.payload) not in sizes:
        raise DsaconError(f"{what} has {len(packet.payload)} bytes, expected {sizes}")
    (error,) = struct.unpack_from("<H", packet.payload)
    if error:
        raise DsaconError(f"the DSACON32m answered {what} with error code {error}")


@dataclass(frozen=True)
class ControllerInfo:
    serial: int
    hw_version: int
    sw_version: int
    status: int
    features: int


@dataclass(frozen=True)
class MatrixInfo:
    cells_x: int
    cells_y: int
    texel_width_mm: float
    texel_height_mm: float
    fullscale: float

    @property
    def cells(self) -> int:
        return self.cells_x * self.cells_y


def decode_ack(packet: Packet) -> None:
    _check(packet, ACQUISITION, (2,), "the acquisition reply")


def decode_controller_info(packet: Packet) -> ControllerInfo:
    _check(packet, CONTROLLER_INFO, CONTROLLER_INFO_SIZES, "the controller info")
    serial, hw, sw, status, features = struct.unpack_from("<IBHBB", packet.payload, 2)
    return ControllerInfo(serial, hw, sw, status, features)


def decode_sensor_info(packet: Packet) -> int:
    """The number of matrices the sensor reports."""
    _check(packet, SENSOR_INFO, (SENSOR_INFO_SIZE,), "the sensor info")
    (matrices,) = struct.unpack_from("<H", packet.payload, 2)
    return int(matrices)


def decode_matrix_info(packet: Packet) -> MatrixInfo:
    _check(packet, MATRIX_INFO, (MATRIX_INFO_SIZE,), "a matrix info")
    width, height, cells_x, cells_y = struct.unpack_from("<ffHH", packet.payload, 2)
    (fullscale,) = struct.unpack_from("<f", packet.payload, 47)
    if not 0 < cells_x * cells_y <= 1024:
        raise DsaconError(f"a matrix of {cells_x} × {cells_y} cells is not a tactile pad")
    return MatrixInfo(cells_x, cells_y, width, height, fullscale)


def decode_frame(packet: Packet, cells: int) -> tuple[int, np.ndarray]:
    """A full frame: its timestamp (ms, the controller's clock) and its ``cells`` texels."""
    if packet.packet_id != FULL_FRAME:
        raise DsaconError(f"expected a full frame, got 0x{packet.packet_id:02x}")
    if len(packet.payload) < 5:
        raise DsaconError(f"a full frame of {len(packet.payload)} bytes has no header")
    stamp_ms, flags = struct.unpack_from("<IB", packet.payload)
    body = packet.payload[5:]
    if len(body) % 2:
        raise DsaconError("a full frame's texels are u16 units, but an odd byte is left")
    units = np.frombuffer(body, dtype="<u2")
    texels = np.repeat(units & TEXEL_MAX, units >> 12) if flags & FLAG_RLE else units
    if texels.size != cells:
        raise DsaconError(f"a full frame carries {texels.size} texels, the matrices {cells}")
    if (texels > TEXEL_MAX).any():
        raise DsaconError("a texel is over 12 bits")
    return int(stamp_ms), texels.astype(np.int64)


def encode_frame(stamp_ms: int, texels: np.ndarray, rle: bool = True) -> bytes:
    """A full frame packet (what the controller sends; the emulator's half)."""
    values = np.asarray(texels, dtype=np.int64).ravel()
    if values.size and (values.min() < 0 or values.max() > TEXEL_MAX):
        raise ValueError("texels are 12-bit values")
    header = struct.pack("<IB", stamp_ms & 0xFFFFFFFF, FLAG_RLE if rle else 0)
    if not rle:
        return encode(FULL_FRAME, header + values.astype("<u2").tobytes())
    units: list[int] = []
    index = 0
    while index < values.size:
        run = 1
        while (
            run < RLE_RUN_MAX and index + run < values.size and values[index + run] == values[index]
        ):
            run += 1
        units.append(run << 12 | int(values[index]))
        index += run
    return encode(FULL_FRAME, header + np.asarray(units, dtype="<u2").tobytes())


def to_pads(
    texels: np.ndarray, matrices: list[MatrixInfo], shape: tuple[int, int, int]
) -> np.ndarray:
    """The frame's matrices as ``Tactile``'s pads (``shape``: pads × rows × columns).

    A matrix of another size than the schema's pad is sampled at its nearest cells (a
    6 × 14 pad, the Gazebo model's, loses one row in 14), so a contact keeps its values: an
    average would blur a single loaded cell under the grasp rule's contact floor.
    """
    pads, rows, cols = shape
    if len(matrices) != pads:
        raise DsaconError(f"the sensor has {len(matrices)} matrices; a hand has {pads} pads")
    out = np.zeros(shape, dtype=np.int64)
    offset = 0
    for index, matrix in enumerate(matrices):
        cells = texels[offset : offset + matrix.cells].reshape(matrix.cells_y, matrix.cells_x)
        offset += matrix.cells
        y = np.minimum((np.arange(rows) + 0.5) * matrix.cells_y / rows, matrix.cells_y - 1)
        x = np.minimum((np.arange(cols) + 0.5) * matrix.cells_x / cols, matrix.cells_x - 1)
        out[index] = cells[np.ix_(y.astype(int), x.astype(int))]
    return out
