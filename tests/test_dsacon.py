"""The DSACON32m tactile controller's protocol, against SDHLibrary's vectors and an emulator.

The codec is checked against the bytes HARDWARE.md §2 quotes from SDHLibrary; the client
(services/gripper/tactile.py) against the byte-level emulator (sim/emulators.py) on TCP
and on a pseudo-terminal through pyserial, with a slow start-up, spoiled CRCs and a line
that goes away.
"""

import struct
import time
from collections.abc import Iterator

import numpy as np
import pytest

from services.gripper import dsacon
from services.gripper.tactile import DeviceClock, DsaconTactile, StaleTactileError
from sim.emulators import DsaconEmulator, Served, resample_pads
from tests.conftest import wait_for

RNG = np.random.default_rng(7)


def _pads() -> np.ndarray:
    pads = RNG.integers(0, 4096, (6, 13, 6))
    pads[:, :4] = 0  # runs of zeros, as an unloaded pad has: RLE has work to do
    return pads


class TestCodec:
    def test_the_crc_matches_sdhlibrarys_check_value(self) -> None:
        assert dsacon.crc16(b"123456789") == 0x6EB4

    @pytest.mark.parametrize(
        "packet, wire",
        [
            (dsacon.set_framerate(0, rle=True, acquire=False), "aa aa aa 03 03 00 01 00 00 2f 6a"),
            (dsacon.set_framerate(30, rle=True, acquire=True), "aa aa aa 03 03 00 81 1e 00 2c 76"),
            (dsacon.query(dsacon.MATRIX_INFO, 0), "aa aa aa 0b 01 00 00 cb fb"),
        ],
    )
    def test_commands_are_the_bytes_sdhlibrary_sends(self, packet: bytes, wire: str) -> None:
        assert packet == bytes.fromhex(wire)

    def test_a_query_without_payload_has_no_crc(self) -> None:
        assert dsacon.query(dsacon.SENSOR_INFO) == bytes.fromhex("aaaaaa020000")

    def test_more_than_30_frames_a_second_is_refused(self) -> None:
        with pytest.raises(ValueError, match="at most 30"):
            dsacon.set_framerate(31)

    def test_the_reader_finds_packets_in_any_chunking_and_skips_what_is_not_one(self) -> None:
        stream = (
            dsacon.STARTUP_MARK * 3
            + dsacon.query(dsacon.SENSOR_INFO)
            + b"\xaa\x17noise"
            + dsacon.set_framerate(30)
            + dsacon.encode_frame(1234, _pads().ravel())
        )
        reader, packets = dsacon.PacketReader(), []
        for byte in stream:
            packets += reader.feed(bytes([byte]))
        assert [p.packet_id for p in packets] == [2, 3, 0]
        assert reader.crc_errors == 0 and reader.skipped == len(dsacon.STARTUP_MARK) * 3 + 7

    def test_a_packet_with_a_bad_crc_is_dropped_and_the_next_one_read(self) -> None:
        good = dsacon.set_framerate(30)
        bad = good[:-1] + bytes([good[-1] ^ 0x01])
        reader = dsacon.PacketReader()
        packets = reader.feed(bad + good)
        assert len(packets) == 1 and packets[0].payload == good[6:-2]
        assert reader.crc_errors == 1

    @pytest.mark.parametrize("rle", [True, False])
    def test_a_frame_decodes_to_the_texels_it_was_made_of(self, rle: bool) -> None:
        texels = np.concatenate([np.zeros(40, int), np.full(3, 4095), _pads().ravel()[:425]])
        packet = dsacon.PacketReader().feed(dsacon.encode_frame(0xFFFFFFF0, texels, rle=rle))[0]
        stamp, decoded = dsacon.decode_frame(packet, texels.size)
        assert stamp == 0xFFFFFFF0 and np.array_equal(decoded, texels)

    def test_runs_longer_than_15_are_split_as_the_4_bit_count_needs(self) -> None:
        packet = dsacon.PacketReader().feed(dsacon.encode_frame(0, np.zeros(100, int)))[0]
        units = np.frombuffer(packet.payload[5:], "<u2")
        assert (units >> 12).tolist() == [15] * 6 + [10]

    def test_a_frame_of_the_wrong_size_is_refused(self) -> None:
        packet = dsacon.PacketReader().feed(dsacon.encode_frame(0, np.zeros(467, int)))[0]
        with pytest.raises(dsacon.DsaconError, match="467 texels"):
            dsacon.decode_frame(packet, 468)

    def test_the_controller_info_is_read_at_the_18_bytes_the_device_sends(self) -> None:
        payload = struct.pack("<HIBHBBBBIH", 0, 99, 1, 276, 0x80, 0x10, 1, 0, 0, 0)
        for size in (18, 19):
            info = dsacon.decode_controller_info(
                dsacon.Packet(dsacon.CONTROLLER_INFO, payload[:size])
            )
            assert info.serial == 99 and info.sw_version == 276
        with pytest.raises(dsacon.DsaconError, match="error code 5"):
            error = struct.pack("<H", 5) + payload[2:18]
            dsacon.decode_controller_info(dsacon.Packet(dsacon.CONTROLLER_INFO, error))

    def test_pads_of_another_size_keep_a_single_loaded_cell(self) -> None:
        matrices = [dsacon.MatrixInfo(6, 14, 3.4, 3.4, 4095.0)] * 6
        texels = np.zeros((6, 14, 6), int)
        texels[2, 7, 3] = 3000  # one contact on finger 2's proximal pad
        pads = dsacon.to_pads(texels.ravel(), matrices, (6, 13, 6))
        assert pads.shape == (6, 13, 6) and pads.max() == 3000 and pads[2].max() == 3000
        assert pads.sum() == 3000

    def test_the_pad_order_is_the_matrix_order(self) -> None:
        matrices = [dsacon.MatrixInfo(6, 13, 3.4, 3.4, 4095.0)] * 6
        texels = np.repeat(np.arange(6), 78)
        pads = dsacon.to_pads(texels, matrices, (6, 13, 6))
        assert [int(pad.max()) for pad in pads] == list(range(6))


class TestClockMap:
    def test_the_fastest_frame_sets_the_offset(self) -> None:
        clock = DeviceClock()
        host = 1_000_000_000_000
        assert clock.stamp(100, host + 100_000_000 + 3_000_000) == host + 103_000_000
        # A frame that came through 2 ms faster moves every stamp 1 ms earlier.
        assert clock.stamp(133, host + 133_000_000 + 2_000_000) == host + 135_000_000
        assert clock.stamp(166, host + 166_000_000 + 9_000_000) == host + 168_000_000

    def test_the_counter_wraps_without_a_jump(self) -> None:
        clock = DeviceClock()
        first = clock.stamp(0xFFFFFFF0, 10**15)
        assert clock.stamp(0x10, 10**15 + 32_000_000) - first == 32_000_000


@pytest.fixture
def pads() -> np.ndarray:
    return _pads()


def _serve(pads: np.ndarray, endpoint: str, **emulator: object) -> Served:
    return Served(DsaconEmulator(lambda: pads, **emulator), endpoint)  # type: ignore[arg-type]


def _first_frame(tactile: DsaconTactile, timeout: float = 10.0) -> np.ndarray:
    def frame() -> list[np.ndarray]:
        try:
            return [tactile.pads()]
        except StaleTactileError:
            return []

    return wait_for(frame, timeout, every=0.01)[0]


@pytest.fixture
def closing() -> Iterator[list]:
    opened: list = []
    yield opened
    for thing in reversed(opened):
        thing.close()


def _client(
    pads: np.ndarray, endpoint: str, closing: list, **emulator: object
) -> tuple[Served, DsaconTactile]:
    """An emulator serving ``pads`` and the client reading it, both closed after the test."""
    served = _serve(pads, endpoint, **emulator)
    closing.append(served)
    tactile = DsaconTactile(served.path)
    closing.append(tactile)
    return served, tactile


@pytest.mark.parametrize("endpoint", ["tcp:127.0.0.1:0", "pty"])
def test_the_client_reads_the_pads_the_controller_sends(pads, closing, endpoint) -> None:
    served, tactile = _client(pads, endpoint, closing)
    assert np.array_equal(_first_frame(tactile), pads)
    time.sleep(1.0)
    status = tactile.status()
    assert status["pads"] == ["6x13"] * 6 and status["controller_serial"] == 1234
    assert 25 <= status["frames"] <= 33  # 30 fps
    stamp, _ = tactile.frame()
    assert 0 <= time.time_ns() - stamp < 100_000_000  # on the host's clock, not the device's
    # The bring-up SDHLibrary does: stop, controller, sensor, six matrices, start.
    emulator = served.emulator
    assert isinstance(emulator, DsaconEmulator)
    assert emulator.commands == [3, 1, 2] + [11] * 6 + [3]


def test_pads_reported_at_another_size_come_out_at_the_schemas(pads, closing) -> None:
    _, tactile = _client(pads, "tcp:127.0.0.1:0", closing, cells=(6, 14))
    got = _first_frame(tactile)
    assert tactile.status()["pads"] == ["6x14"] * 6
    expected = dsacon.to_pads(
        resample_pads(pads, 6, 14).ravel(), [dsacon.MatrixInfo(6, 14, 3.4, 3.4, 4095.0)] * 6,
        (6, 13, 6),
    )  # fmt: skip
    assert got.shape == (6, 13, 6) and np.array_equal(got, expected)


def test_a_slow_start_up_is_waited_out_and_stale_until_then(pads, closing) -> None:
    served = _serve(pads, "tcp:127.0.0.1:0", boot_s=1.5)
    closing.append(served)
    started = time.monotonic()
    tactile = DsaconTactile(served.path, reply_timeout_s=0.6)
    closing.append(tactile)
    with pytest.raises(StaleTactileError, match="no tactile frame yet"):
        tactile.pads()
    assert np.array_equal(_first_frame(tactile), pads)
    assert 1.5 <= time.monotonic() - started < 4.0


def test_frames_with_a_bad_crc_are_counted_and_the_rest_read(pads, closing) -> None:
    _, tactile = _client(pads, "pty", closing, corrupt_every=3)
    assert np.array_equal(_first_frame(tactile), pads)
    time.sleep(1.0)
    status = tactile.status()
    assert status["crc_errors"] >= 8 and status["frames"] >= 16
    assert status["bad_frames"] == 0  # a spoiled frame is dropped whole, never half-read


def test_a_line_that_goes_away_makes_the_pads_stale_until_it_is_back(pads, closing) -> None:
    served = _serve(pads, "tcp:127.0.0.1:0")
    tactile = DsaconTactile(served.path, max_age_s=0.2)
    closing.append(tactile)
    _first_frame(tactile)
    port = int(served.path.rpartition(":")[2])
    served.close()  # unplugged
    time.sleep(0.5)
    with pytest.raises(StaleTactileError, match="ms old"):
        tactile.pads()
    back = _serve(pads, f"tcp:127.0.0.1:{port}")
    closing.append(back)
    assert np.array_equal(_first_frame(tactile), pads)
    assert tactile.status()["bring_ups"] == 2


def test_a_controller_that_never_answers_is_said_so(closing) -> None:
    served = Served(DsaconEmulator(lambda: None, boot_s=3600.0), "tcp:127.0.0.1:0")
    closing.append(served)
    tactile = DsaconTactile(served.path, reply_timeout_s=0.2)
    closing.append(tactile)
    wait_for(lambda: tactile.last_error and "does not answer" in tactile.last_error, 5)
    with pytest.raises(StaleTactileError, match="does not answer"):
        tactile.pads()
