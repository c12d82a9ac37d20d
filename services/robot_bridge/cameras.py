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

FrameHandler = Callable[[int, np.ndarray], None]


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
class KortexCamera:
    """The Gen3's wrist camera: RTSP colour and depth, intrinsics from VisionConfig."""

    def __init__(self, config: KortexConfig) -> None:
        try:
            from kortex_api.autogen.client_stubs.VisionConfigClientRpc import VisionConfigClient
            from kortex_api.autogen.messages import VisionConfig_pb2
        except ImportError as error:
            raise BackendError(KORTEX_INSTALL) from error
        self.ip = config.ip
        self._session = KortexSession(config, 10000)
        self._vision = VisionConfigClient(self._session.router)
        self._vision_pb2 = VisionConfig_pb2
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    def start(self, on_color: FrameHandler, on_depth: FrameHandler, on_bad: BadHandler) -> None:
        def stream(url: str, handler: FrameHandler, depth: bool) -> None:
            import cv2

            capture = cv2.VideoCapture(url, cv2.CAP_FFMPEG)
            if depth:
                capture.set(cv2.CAP_PROP_CONVERT_RGB, 0)  # keep 16-bit depth as it comes
            while not self._stop.is_set():
                ok, frame = capture.read()
                stamp = time.time_ns()
                if not ok:
                    on_bad(url, "no frame")
                    self._stop.wait(0.5)
                    capture.open(url, cv2.CAP_FFMPEG)
                    continue
                handler(stamp, frame if depth else frame[..., ::-1])  # OpenCV gives BGR
            capture.release()

        for url, handler, depth in (
            (f"rtsp://{self.ip}/color", on_color, False),
            (f"rtsp://{self.ip}/depth", on_depth, True),
        ):
            thread = threading.Thread(target=stream, args=(url, handler, depth), daemon=True)
            thread.start()
            self._threads.append(thread)

    def intrinsics(self) -> dict[str, float] | None:
        pb2 = self._vision_pb2
        sensor = pb2.SensorIdentifier()
        sensor.sensor = pb2.SENSOR_COLOR
        parameters = self._vision.GetIntrinsicParameters(sensor)
        return {
            "width": parameters.width,
            "height": parameters.height,
            "fx": parameters.focal_length_x,
            "fy": parameters.focal_length_y,
            "cx": parameters.principal_point_x,
            "cy": parameters.principal_point_y,
            "depth_scale": 0.001,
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
