"""The robot_bridge service: backend data in, PROTOCOL.md messages out."""

import threading
from typing import Any

import cv2
import numpy as np

from common.service import Service
from common.session import ZenohSettings
from services.robot_bridge.backends import Backend, KortexBackend, SimBackend
from services.robot_bridge.feedback import FeedbackError, RateLimiter, joint_state_fields

CAMERA_INFO_PERIOD_S = 1.0  # and on change: a change is published at the next tick
JPEG_QUALITY = 90


class RobotBridge(Service):
    def __init__(
        self,
        robot: str,
        settings: ZenohSettings,
        *,
        backend: str,
        rate_hz: float,
        kortex: dict[str, str] | None = None,
    ) -> None:
        super().__init__("robot_bridge", [robot], settings)
        self.robot = robot
        self.backend_name = backend
        self.rate_hz = rate_hz
        self.kortex = kortex or {}
        self.limiter = RateLimiter(rate_hz)
        self._lock = threading.Lock()
        self._intrinsics: dict[str, float] | None = None
        self._last_frame_stamp: int | None = None
        self._info_thread: threading.Thread | None = None
        self.frames = {"color": 0, "depth": 0}

    def setup(self) -> None:
        self.joints = self.publisher(self.robot, "joint_states")
        self.color = self.publisher(self.robot, "camera/color")
        self.depth = self.publisher(self.robot, "camera/depth")
        self.info = self.publisher(self.robot, "camera/info")
        if self.backend_name == "sim":
            self.backend: Backend = SimBackend(self.session, self.robot)
        else:
            self.backend = KortexBackend(
                self.kortex["ip"],
                self.kortex["username"],
                self.kortex["password"],
                max(self.rate_hz, 100.0),
            )
        self.backend.start(self._on_feedback, self._on_color, self._on_depth, self._on_bad)
        # Intrinsics are a request to the device: asked from a thread of our own, never
        # from inside a data callback.
        self._info_thread = threading.Thread(target=self._info_loop, name="camera-info")
        self._info_thread.start()

    def _on_bad(self, source: str, reason: str) -> None:
        self.counters.count_received()
        self.reject(source, "backend", reason)

    def _on_feedback(self, stamp_ns: int, actuators: list[Any]) -> None:
        self.counters.count_received()
        with self._lock:
            if not self.limiter.admit(stamp_ns):
                return
        try:
            fields = joint_state_fields(actuators)
        except FeedbackError as error:
            self.reject("arm/feedback", "feedback", str(error))
            return
        self.joints.publish(stamp_ns=stamp_ns, **fields)

    def _on_color(self, stamp_ns: int, rgb: np.ndarray) -> None:
        self.counters.count_received()
        ok, jpeg = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            self.reject("camera/color", "encode", "OpenCV could not encode the frame")
            return
        height, width = rgb.shape[:2]
        self.color.publish(
            stamp_ns=stamp_ns, format="jpeg", width=width, height=height, data=jpeg.tobytes()
        )
        self.frames["color"] += 1
        self._last_frame_stamp = stamp_ns

    def _on_depth(self, stamp_ns: int, depth: np.ndarray) -> None:
        self.counters.count_received()
        if depth.dtype != np.uint16 or depth.ndim != 2:
            self.reject("camera/depth", "frame", f"depth frame {depth.dtype} {depth.shape}")
            return
        height, width = depth.shape
        self.depth.publish(
            stamp_ns=stamp_ns,
            width=width,
            height=height,
            encoding="16UC1",
            data=depth.astype("<u2", copy=False).tobytes(),
        )
        self.frames["depth"] += 1

    def _info_loop(self) -> None:
        while not self.stop_event.wait(CAMERA_INFO_PERIOD_S):
            stamp_ns = self._last_frame_stamp
            if stamp_ns is None:
                continue
            try:
                intrinsics = self.backend.intrinsics()
            except Exception as error:  # the device may be gone; keep asking
                self.counters.note_error(f"camera intrinsics: {error!r}")
                continue
            if intrinsics is None:
                continue
            if intrinsics != self._intrinsics:
                self.log.info("camera intrinsics %s", intrinsics)
                self._intrinsics = intrinsics
            self.info.publish(
                stamp_ns=stamp_ns,
                width=int(intrinsics["width"]),
                height=int(intrinsics["height"]),
                fx=float(intrinsics["fx"]),
                fy=float(intrinsics["fy"]),
                cx=float(intrinsics["cx"]),
                cy=float(intrinsics["cy"]),
                depth_scale=float(intrinsics["depth_scale"]),
                frame=f"{self.robot}_wrist_camera",
            )

    def teardown(self) -> None:
        if self._info_thread is not None:
            self._info_thread.join(timeout=3)
        backend = getattr(self, "backend", None)
        if backend is not None:
            backend.close()

    def status_extra(self) -> dict[str, Any]:
        return {"backend": self.backend_name, "rate_hz": self.rate_hz, "frames": dict(self.frames)}
