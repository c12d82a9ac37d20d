"""An Intel RealSense camera (``--camera realsense``) through pyrealsense2 (HARDWARE.md §4).

Depth is registered to colour by the SDK itself (``rs.align`` to the colour stream), so
``camera/depth`` is in ``camera/color``'s geometry as PROTOCOL.md asks; the intrinsics are
the colour stream's, and the depth scale is the one each depth frame carries (its
``depth_units``: a D4xx reads 0.001 m by default, but a user may set another). Stamps are
the SDK's frame timestamps: global time (the device's clock, mapped by librealsense onto the
host's) is switched on where the device has it, and a frame still stamped on the device's
own clock is mapped onto the host's here (common/clockmap.py). A frameset that lacks depth
or colour (the syncer's first may hold colour only) is skipped.

pyrealsense2 needs ``libusb-1.0.so.0``: Debian's ``libusb-1.0-0``, or the ``libusb-package``
wheel, which is loaded first when present. Both are in the ``realsense`` extra.
"""

import ctypes
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.clockmap import ClockMap
from common.flags import setting
from common.registry import BackendError

log = logging.getLogger("handover.robot_bridge")
REALSENSE_INSTALL = (
    "the realsense camera needs pyrealsense2: `.venv/bin/pip install -e '.[realsense]'` "
    "(pyrealsense2 and libusb-package)"
)
FrameHandler = Callable[[int, np.ndarray], None]


def load_realsense() -> Any:
    """pyrealsense2, with libusb loaded first from the libusb-package wheel if it is there."""
    try:
        import libusb_package

        ctypes.CDLL(str(libusb_package.get_library_path()), mode=ctypes.RTLD_GLOBAL)
    except (ImportError, OSError, TypeError):
        pass  # the system's libusb, if any
    try:
        import pyrealsense2 as rs
    except ImportError as error:
        raise BackendError(f"{REALSENSE_INSTALL} ({error})") from error
    return rs


def check_realsense_available() -> None:
    load_realsense()


@dataclass(frozen=True)
class RealSenseConfig:
    serial: str = setting("", "the camera's serial number (empty: the first one found)")
    width: int = setting(640, "colour and depth width (px)")
    height: int = setting(480, "colour and depth height (px)")
    fps: int = setting(30, "frames a second (6, 15, 30, 60, 90 on a D4xx)")

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"a {self.width}×{self.height} image has no pixels")
        if not 0 < self.fps <= 90:
            raise ValueError(f"a RealSense streams up to 90 fps, not {self.fps}")


class RealSenseCamera:
    """Colour and registered depth from a RealSense, on a thread of its own.

    ``frames`` is what gives framesets (``wait_for_frames(timeout_ms)``): by default a
    pipeline on the device ``config`` names; a test passes a software device's syncer.
    """

    def __init__(self, config: RealSenseConfig, frames: Any = None) -> None:
        self.rs = load_realsense()
        self.config = config
        self._pipeline: Any = None
        if frames is None:
            frames = self._start_pipeline()
        self.frames = frames
        self.align = self.rs.align(self.rs.stream.color)
        self.clock = ClockMap()
        self._intrinsics: dict[str, float] | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.skipped = 0

    def _start_pipeline(self) -> Any:
        rs, config = self.rs, self.config
        pipeline_config = rs.config()
        if config.serial:
            pipeline_config.enable_device(config.serial)
        size = (config.width, config.height)
        pipeline_config.enable_stream(rs.stream.depth, *size, rs.format.z16, config.fps)
        pipeline_config.enable_stream(rs.stream.color, *size, rs.format.rgb8, config.fps)
        pipeline = rs.pipeline()
        try:
            profile = pipeline.start(pipeline_config)
        except RuntimeError as error:
            raise BackendError(f"no RealSense to stream from ({error})") from error
        for sensor in profile.get_device().query_sensors():
            if sensor.supports(rs.option.global_time_enabled):
                sensor.set_option(rs.option.global_time_enabled, 1.0)
        self._pipeline = pipeline
        return pipeline

    def start(
        self, on_color: FrameHandler, on_depth: FrameHandler, on_bad: Callable[[str, str], None]
    ) -> None:
        def run() -> None:
            while not self._stop.is_set():
                try:
                    frameset = self.frames.wait_for_frames(500)
                except RuntimeError:
                    continue  # no frame within the timeout
                try:
                    self.handle(frameset, on_color, on_depth)
                except (RuntimeError, ValueError) as error:
                    on_bad("realsense", repr(error))

        self._thread = threading.Thread(target=run, name="realsense", daemon=True)
        self._thread.start()

    def handle(self, frameset: Any, on_color: FrameHandler, on_depth: FrameHandler) -> None:
        """One frameset: colour and its registered depth out, or nothing if it lacks one."""
        if not frameset.get_depth_frame() or not frameset.get_color_frame():
            self.skipped += 1
            return
        aligned = self.align.process(frameset)
        depth, color = aligned.get_depth_frame(), aligned.get_color_frame()
        stamp = self.stamp(color)
        intrinsics = color.get_profile().as_video_stream_profile().get_intrinsics()
        self._intrinsics = {
            "width": float(intrinsics.width),
            "height": float(intrinsics.height),
            "fx": float(intrinsics.fx),
            "fy": float(intrinsics.fy),
            "cx": float(intrinsics.ppx),
            "cy": float(intrinsics.ppy),
            "depth_scale": float(depth.get_units()),
        }
        on_color(stamp, np.array(color.get_data(), dtype=np.uint8, copy=True))
        on_depth(stamp, np.array(depth.get_data(), dtype=np.uint16, copy=True))

    def stamp(self, frame: Any) -> int:
        """The frame's time on the host's clock (ns)."""
        stamp_ns = round(frame.get_timestamp() * 1e6)
        if frame.get_frame_timestamp_domain() == self.rs.timestamp_domain.hardware_clock:
            return self.clock.stamp(stamp_ns, time.time_ns())
        return stamp_ns  # global time or system time: the host's clock already

    def intrinsics(self) -> dict[str, float] | None:
        return self._intrinsics

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        if self._pipeline is not None:
            self._pipeline.stop()
