"""``robot_bridge --camera realsense``, through the SDK itself: a software device fed the
simulated world's frames (HARDWARE.md §4), read by the backend as a camera would be.

The SDK aligns depth to colour, so what comes out is in colour's geometry whatever the depth
sensor's offset; the depth scale is the frame's, and stamps are on the host's clock.
"""

import time
from typing import Any

import numpy as np
import pytest
from scipy import ndimage

from services.robot_bridge.realsense import RealSenseCamera, RealSenseConfig, load_realsense

rs = load_realsense()


class SoftwareCamera:
    """A RealSense made of the SDK's software device: depth and colour sensors, a syncer."""

    def __init__(
        self,
        size: tuple[int, int],
        color_f: float,
        depth_f: float,
        baseline_m: float = 0.0,
        units: float = 0.001,
    ) -> None:
        self.width, self.height = size
        self.units = units
        self.device = rs.software_device()
        self.depth_sensor = self.device.add_sensor("Depth")
        self.color_sensor = self.device.add_sensor("Color")
        self.depth_profile = self.depth_sensor.add_video_stream(
            self._stream(rs.stream.depth, rs.format.z16, 2, depth_f, 1)
        )
        self.color_profile = self.color_sensor.add_video_stream(
            self._stream(rs.stream.color, rs.format.rgb8, 3, color_f, 2)
        )
        self.depth_sensor.add_read_only_option(rs.option.depth_units, units)
        extrinsics = rs.extrinsics()
        extrinsics.rotation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]
        extrinsics.translation = [baseline_m, 0.0, 0.0]
        self.depth_profile.register_extrinsics_to(self.color_profile, extrinsics)
        self.device.create_matcher(rs.matchers.dlr_c)
        self.syncer = rs.syncer()
        self.depth_sensor.open(self.depth_profile)
        self.color_sensor.open(self.color_profile)
        self.depth_sensor.start(self.syncer)
        self.color_sensor.start(self.syncer)
        self.number = 0
        self.kept: list[np.ndarray] = []  # the SDK reads the pixels after the call returns

    def _stream(self, kind: Any, fmt: Any, bpp: int, focal: float, uid: int) -> Any:
        intrinsics = rs.intrinsics()
        intrinsics.width, intrinsics.height = self.width, self.height
        intrinsics.fx = intrinsics.fy = focal
        intrinsics.ppx, intrinsics.ppy = (self.width - 1) / 2, (self.height - 1) / 2
        intrinsics.model, intrinsics.coeffs = rs.distortion.none, [0.0] * 5
        stream = rs.video_stream()
        stream.type, stream.fmt, stream.bpp = kind, fmt, bpp
        stream.width, stream.height, stream.fps = self.width, self.height, 30
        stream.intrinsics, stream.index, stream.uid = intrinsics, 0, uid
        return stream

    def close(self) -> None:
        for sensor in (self.depth_sensor, self.color_sensor):
            sensor.stop()
            sensor.close()

    def push(self, color: np.ndarray, depth: np.ndarray, stamp_ms: float, domain: Any) -> None:
        self.number += 1
        for sensor, profile, pixels, bpp in (
            (self.depth_sensor, self.depth_profile, depth, 2),
            (self.color_sensor, self.color_profile, color, 3),
        ):
            pixels = np.ascontiguousarray(pixels)
            self.kept = [*self.kept[-7:], pixels]
            frame = rs.software_video_frame()
            frame.pixels, frame.stride, frame.bpp = pixels, self.width * bpp, bpp
            frame.timestamp = stamp_ms + (self.number - 1) * 1000 / 30  # the syncer wants each new
            frame.domain, frame.frame_number = domain, self.number
            frame.profile = profile.as_video_stream_profile()
            if bpp == 2:
                frame.depth_units = self.units
            sensor.on_video_frame(frame)


@pytest.fixture(scope="module")
def world_frame() -> tuple[np.ndarray, np.ndarray, float]:
    """The simulated world's wrist camera, the bottle held: colour, depth (mm), focal (px)."""
    from sim.lab import Lab

    lab = Lab(camera_size=(424, 240))
    lab.reset(grasp="power")
    color, depth = lab.render()
    focal = lab.intrinsics().fx
    lab.close()
    return color, depth, focal


def _read(camera: SoftwareCamera, frames: int, **push: Any) -> tuple[RealSenseCamera, list]:
    """Push ``frames`` pairs; hand each frameset the syncer makes to the backend."""
    config = RealSenseConfig(width=camera.width, height=camera.height)
    backend = RealSenseCamera(config, camera.syncer)
    got: list[tuple[str, int, np.ndarray]] = []
    try:
        for _ in range(frames):
            camera.push(**push)
            deadline = time.monotonic() + 0.5
            while time.monotonic() < deadline:
                frameset = camera.syncer.poll_for_frames()
                if frameset:
                    backend.handle(
                        frameset,
                        lambda stamp, rgb: got.append(("color", stamp, rgb)),
                        lambda stamp, mm: got.append(("depth", stamp, mm)),
                    )
                else:
                    time.sleep(0.005)
        assert any(kind == "depth" for kind, _, _ in got), "no frameset held both frames"
    finally:
        backend.close()
        camera.close()
    return backend, got


def test_the_worlds_frames_come_out_as_they_went_in_when_the_sensors_coincide(world_frame) -> None:
    color, depth, focal = world_frame
    camera = SoftwareCamera((424, 240), focal, focal)
    stamp_ms = time.time() * 1000
    backend, got = _read(
        camera,
        4,
        color=color,
        depth=depth,
        stamp_ms=stamp_ms,
        domain=rs.timestamp_domain.global_time,
    )
    (_, stamp, rgb) = next(g for g in got if g[0] == "color")
    (_, _, mm) = next(g for g in got if g[0] == "depth")
    assert np.array_equal(rgb, color)
    # Global time: the host's clock already (the first frameset read may be a later one).
    frames_in = (stamp - stamp_ms * 1e6) / (1e9 / 30)
    assert abs(frames_in - round(frames_in)) < 1e-3
    # Alignment is then a no-op, but for holes (0, no depth: about 4 % of the pixels, where
    # no depth pixel's projected corners land) and depth edges, where the nearer surface may
    # take the pixel beside it.
    near = ndimage.minimum_filter(depth.astype(int), size=3)
    far = ndimage.maximum_filter(depth.astype(int), size=3)
    aligned = mm.astype(int)
    filled = aligned > 0
    assert filled.mean() > 0.9 and (np.abs(aligned - depth)[filled] <= 1).mean() > 0.97
    assert np.all((aligned[filled] >= near[filled]) & (aligned[filled] <= far[filled]))
    intrinsics = backend.intrinsics()
    assert intrinsics is not None and intrinsics["fx"] == pytest.approx(focal, rel=1e-5)
    assert intrinsics["width"] == 424 and intrinsics["depth_scale"] == pytest.approx(0.001)


def test_depth_from_a_sensor_beside_the_colour_one_is_moved_into_colours_geometry() -> None:
    # A wall at 1 m and a 20 cm square at 0.5 m, seen by a depth sensor 15 mm to the colour
    # sensor's left: in colour's geometry the square's edge sits fx · 15 mm / 0.5 m = 18 px
    # from where the depth sensor saw it.
    width, height, focal = 424, 240, 600.0
    depth = np.full((height, width), 1000, np.uint16)
    depth[70:170, 160:260] = 500
    camera = SoftwareCamera((width, height), focal, focal, baseline_m=-0.015)
    color = np.zeros((height, width, 3), np.uint8)
    _, got = _read(
        camera, 4, color=color, depth=depth, stamp_ms=1.0, domain=rs.timestamp_domain.global_time
    )
    mm = next(g for g in got if g[0] == "depth")[2]
    row = mm[120]
    near = np.flatnonzero((row > 0) & (row < 750))
    assert abs(near[0] - (160 - 18)) <= 2 and abs(near[-1] - (259 - 18)) <= 2
    assert row[400] == 1000  # the wall stays where it was, 9 px moved at 1 m, still 1 m


def test_the_depth_scale_is_the_frames(world_frame) -> None:
    color, depth, focal = world_frame
    camera = SoftwareCamera((424, 240), focal, focal, units=0.0001)  # a D4xx's fine mode
    backend, _ = _read(
        camera, 6, color=color, depth=depth, stamp_ms=time.time() * 1000,
        domain=rs.timestamp_domain.global_time,
    )  # fmt: skip
    intrinsics = backend.intrinsics()
    assert intrinsics is not None and intrinsics["depth_scale"] == pytest.approx(0.0001)


class _Frame:
    """What ``stamp`` reads of a frame: its timestamp (ms) and the clock it is on."""

    def __init__(self, stamp_ms: float, domain: Any) -> None:
        self.stamp_ms, self.domain = stamp_ms, domain

    def get_timestamp(self) -> float:
        return self.stamp_ms

    def get_frame_timestamp_domain(self) -> Any:
        return self.domain


def test_a_hardware_clock_frame_is_put_on_the_hosts_clock_by_its_fastest_arrival(
    monkeypatch,
) -> None:
    """The camera's own clock (ms since it powered up) is mapped onto the host's by the
    smallest arrival delay seen (common/clockmap.py): a frame acquired at host time T comes
    out at T plus that delay, whatever its own delay; global time passes as it came."""
    import services.robot_bridge.realsense as realsense

    camera = RealSenseCamera(RealSenseConfig(), frames=object())
    rng = np.random.default_rng(3)
    host_start_ns, device_start_ms = 1_750_000_000_000_000_000, 12_345.0
    fastest_ms = 2.0
    now = {"ns": 0}
    monkeypatch.setattr(realsense.time, "time_ns", lambda: now["ns"])
    errors = []
    for k in range(90):  # 3 s at 30 frames a second
        acquired_ns = host_start_ns + round(k * 1e9 / 30)
        delay_ms = fastest_ms if k == 40 else rng.uniform(fastest_ms + 0.5, 12.0)
        now["ns"] = acquired_ns + round(delay_ms * 1e6)
        frame = _Frame(device_start_ms + k * 1000 / 30, rs.timestamp_domain.hardware_clock)
        errors.append((camera.stamp(frame) - acquired_ns) / 1e6)
    after_fastest = np.array(errors[40:])
    assert after_fastest == pytest.approx(np.full(50, fastest_ms), abs=1e-3)
    assert all(fastest_ms <= e <= 12.0 for e in errors[:40])  # never before acquisition
    global_frame = _Frame(1_750_000_000_123.0, rs.timestamp_domain.global_time)
    # A double's milliseconds hold a time of day to about 0.25 µs.
    assert abs(camera.stamp(global_frame) - 1_750_000_000_123_000_000) < 1_000
