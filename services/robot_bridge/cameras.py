"""Camera sources: where the colour and depth frames come from, picked by name (``--camera``).

A :class:`CameraSource` calls ``on_color(stamp_ns, rgb)`` (H×W×3 uint8) and
``on_depth(stamp_ns, depth_mm)`` (H×W uint16) as frames arrive, ``on_bad(source, reason)``
for what it could not read, and answers ``intrinsics()`` (a dict of width, height, fx,
fy, cx, cy, depth_scale, or None while unknown). Backends: ``none`` (no camera), ``sim``
(the simulated lab's ``simhw/{robot}/camera/…``), ``kortex`` (the Gen3's wrist vision
module: RTSP colour and depth through OpenCV, intrinsics through Kortex's VisionConfig) and
``realsense`` (:mod:`.realsense`).
"""

import json
import logging
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import msgpack
import numpy as np
import zenoh

from common.registry import BackendError, NoSettings, Registry
from services.robot_bridge.arms import (
    KORTEX_INSTALL,
    BadHandler,
    KortexConfig,
    KortexSession,
    check_kortex_available,
)
from services.robot_bridge.realsense import (
    RealSenseCamera,
    RealSenseConfig,
    check_realsense_available,
)
from services.robot_bridge.registration import (
    GEN3_COLOR,
    GEN3_DEPTH,
    GEN3_DEPTH_TO_COLOR,
    Pinhole,
    register_depth,
)

FrameHandler = Callable[[int, np.ndarray], None]
log = logging.getLogger("handover.robot_bridge")


class CameraSource(Protocol):
    """What the bridge needs of a source of camera frames."""

    def start(self, on_color: FrameHandler, on_depth: FrameHandler, on_bad: BadHandler) -> None: ...

    def intrinsics(self) -> dict[str, float] | None: ...

    def close(self) -> None: ...


# ---- sim ------------------------------------------------------------------------------------
class SimCamera:
    """The simulated lab's wrist camera (``simhw/{robot}/camera/…``, see sim/hardware.py)."""

    def __init__(self, session: zenoh.Session, robot: str) -> None:
        self.session = session
        self.prefix = f"simhw/{robot}/camera"
        self._subscribers: list[Any] = []

    def start(self, on_color: FrameHandler, on_depth: FrameHandler, on_bad: BadHandler) -> None:
        def frame(handler: FrameHandler, channels: int, dtype: str) -> Callable:
            def on_sample(sample: zenoh.Sample) -> None:
                try:
                    body = msgpack.unpackb(sample.payload.to_bytes())
                    shape = (body["height"], body["width"]) + ((channels,) if channels > 1 else ())
                    image = np.frombuffer(body["data"], dtype=dtype).reshape(shape)
                    handler(int(body["stamp_ns"]), image)
                except (ValueError, KeyError, TypeError, msgpack.UnpackException) as error:
                    on_bad(str(sample.key_expr), f"frame: {error!r}")

            return on_sample

        for name, callback in (
            ("color", frame(on_color, 3, "uint8")),
            ("depth", frame(on_depth, 1, "<u2")),
        ):
            self._subscribers.append(
                self.session.declare_subscriber(f"{self.prefix}/{name}", callback)
            )

    def intrinsics(self) -> dict[str, float] | None:
        for reply in self.session.get(f"{self.prefix}/intrinsics", timeout=2.0):
            if reply.ok is not None:
                body = json.loads(reply.ok.payload.to_bytes())
                return None if "error" in body else body
        return None

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()


# ---- kortex ---------------------------------------------------------------------------------
# No clock on the RTSP frames: the stamp is the receipt time less the jitter buffer the ROS
# driver gives its rtspsrc (latency=30): an estimate, not a measurement.
RTSP_LATENCY_NS = 30_000_000


class KortexCamera:
    """The Gen3's wrist camera: RTSP colour and depth, depth registered to colour.

    The calibration (both sensors' intrinsics and the depth-to-colour extrinsics) is read
    once from the vision module through Kortex (its device id from DeviceManager), or, if
    that fails, Kinova's published defaults are used with a warning (registration.py).
    """

    def __init__(self, config: KortexConfig) -> None:
        try:
            from kortex_api.autogen.client_stubs.DeviceManagerClientRpc import (
                DeviceManagerClient,
            )
            from kortex_api.autogen.client_stubs.VisionConfigClientRpc import VisionConfigClient
            from kortex_api.autogen.messages import Common_pb2, VisionConfig_pb2
        except ImportError as error:
            raise BackendError(KORTEX_INSTALL) from error
        self.ip = config.ip
        self._session = KortexSession(config, 10000)
        self._vision = VisionConfigClient(self._session.router)
        self._vision_pb2 = VisionConfig_pb2
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._color_size: tuple[int, int] | None = None
        self.color_k, self.depth_k, self.rotation, self.translation = self._calibration(
            DeviceManagerClient(self._session.router), Common_pb2.VISION
        )

    def _calibration(self, devices: Any, vision_type: int) -> tuple[Any, Any, Any, Any]:
        try:
            handles = devices.ReadAllDevices().device_handle
            ids = [h.device_identifier for h in handles if h.device_type == vision_type]
            if not ids:
                raise BackendError("no vision module among the arm's devices")
            device_id = ids[0]
            pb2 = self._vision_pb2
            color = self._pinhole(pb2.SENSOR_COLOR, device_id)
            depth = self._pinhole(pb2.SENSOR_DEPTH, device_id)
            extrinsics = self._vision.GetExtrinsicParameters(device_id)
            rows = (extrinsics.rotation.row1, extrinsics.rotation.row2, extrinsics.rotation.row3)
            rotation = np.array([[r.column1, r.column2, r.column3] for r in rows])
            move = extrinsics.translation
            translation = np.array([move.t_x, move.t_y, move.t_z])
            log.info(
                "vision module %d: colour %s, depth %s, t %s m",
                device_id,
                color,
                depth,
                translation,
            )
            return color, depth, rotation, translation
        except Exception as error:  # any failure of the device's calls: the defaults
            log.warning(
                "the vision module's calibration could not be read (%r): Kinova's published "
                "defaults are used, and depth registered with them",
                error,
            )
            return GEN3_COLOR, GEN3_DEPTH, *GEN3_DEPTH_TO_COLOR

    def _pinhole(self, sensor_kind: int, device_id: int) -> Pinhole:
        sensor = self._vision_pb2.SensorIdentifier()
        sensor.sensor = sensor_kind
        found = self._vision.GetIntrinsicParameters(sensor, device_id)
        return Pinhole(
            int(found.width), int(found.height), float(found.focal_length_x),
            float(found.focal_length_y), float(found.principal_point_x),
            float(found.principal_point_y),
        )  # fmt: skip

    def register(self, depth_mm: np.ndarray) -> np.ndarray | None:
        """A depth frame in the colour frame's geometry (None until a colour frame came)."""
        if self._color_size is None:
            return None
        height, width = depth_mm.shape
        color = self.color_k.scaled_to(*self._color_size)
        depth = self.depth_k.scaled_to(width, height)
        return register_depth(depth_mm, depth, color, self.rotation, self.translation)

    def start(self, on_color: FrameHandler, on_depth: FrameHandler, on_bad: BadHandler) -> None:
        def color(stamp: int, rgb: np.ndarray) -> None:
            self._color_size = (rgb.shape[1], rgb.shape[0])
            on_color(stamp, rgb)

        def depth(stamp: int, depth_mm: np.ndarray) -> None:
            registered = self.register(depth_mm)
            if registered is not None:
                on_depth(stamp, registered)

        def stream(url: str, handler: FrameHandler, is_depth: bool) -> None:
            import cv2

            capture = cv2.VideoCapture(url, cv2.CAP_FFMPEG)
            if is_depth:
                capture.set(cv2.CAP_PROP_CONVERT_RGB, 0)  # keep 16-bit depth as it comes
            while not self._stop.is_set():
                ok, frame = capture.read()
                stamp = time.time_ns() - RTSP_LATENCY_NS
                if not ok:
                    on_bad(url, "no frame")
                    self._stop.wait(0.5)
                    capture.open(url, cv2.CAP_FFMPEG)
                    continue
                handler(stamp, frame if is_depth else frame[..., ::-1])  # OpenCV gives BGR
            capture.release()

        for url, handler, is_depth in (
            (f"rtsp://{self.ip}/color", color, False),
            (f"rtsp://{self.ip}/depth", depth, True),
        ):
            thread = threading.Thread(target=stream, args=(url, handler, is_depth), daemon=True)
            thread.start()
            self._threads.append(thread)

    def intrinsics(self) -> dict[str, float] | None:
        """The colour sensor's, at the size its frames come in (registered depth shares it)."""
        if self._color_size is None:
            return None
        color = self.color_k.scaled_to(*self._color_size)
        return {
            "width": color.width,
            "height": color.height,
            "fx": color.fx,
            "fy": color.fy,
            "cx": color.cx,
            "cy": color.cy,
            "depth_scale": 0.001,  # GRAY16_LE millimetres
        }

    def close(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=2)
        self._session.close()


class NoCamera:
    """An arm without a camera on this bridge (the detector then sees nothing from it)."""

    def start(self, on_color: FrameHandler, on_depth: FrameHandler, on_bad: BadHandler) -> None:
        pass

    def intrinsics(self) -> dict[str, float] | None:
        return None

    def close(self) -> None:
        pass


CAMERAS: Registry[CameraSource] = Registry("camera")
CAMERAS.register(
    "sim",
    "the simulated lab's wrist camera (handover world)",
    NoSettings,
    lambda _config, context: SimCamera(context.session, context.robot),
)
CAMERAS.register(
    "kortex",
    "the Gen3's wrist vision module (RTSP, VisionConfig on TCP 10000)",
    KortexConfig,
    lambda config, _context: KortexCamera(config),
    check_kortex_available,
)
CAMERAS.register(
    "none",
    "no camera on this bridge (an arm whose camera, if any, is served elsewhere)",
    NoSettings,
    lambda _config, _context: NoCamera(),
)
CAMERAS.register(
    "realsense",
    "an Intel RealSense (pyrealsense2): depth aligned to colour by the SDK",
    RealSenseConfig,
    lambda config, _context: RealSenseCamera(config),
    check_realsense_available,
)
