"""The robot_bridge service: an arm source and a camera source in, PROTOCOL.md messages out."""

import threading
import time
from typing import Any

import cv2
import numpy as np

from common.clockmap import ClockMap
from common.service import Service
from common.session import ZenohSettings
from services.robot_bridge.arms import ARMS, ArmSource, SourceContext, WrenchSource
from services.robot_bridge.cameras import CAMERAS, CameraSource
from services.robot_bridge.feedback import FeedbackError, RateLimiter, joint_state_fields

CAMERA_INFO_PERIOD_S = 1.0  # and on change: a change is published at the next tick
JPEG_QUALITY = 90
ARM_CLOCK_SPAN_NS = 100_000_000  # the arm's samples a camera's receipt stamps are mapped by


class RobotBridge(Service):
    """One arm source and one camera source, each picked by name, as one robot's topics."""

    def __init__(
        self,
        robot: str,
        settings: ZenohSettings,
        *,
        arm: str = "sim",
        camera: str = "sim",
        rate_hz: float,
        arm_settings: Any = None,
        camera_settings: Any = None,
    ) -> None:
        super().__init__("robot_bridge", [robot], settings)
        self.robot = robot
        self.arm_name, self.camera_name = arm, camera
        self.arm_settings = arm_settings or ARMS[arm].settings()
        self.camera_settings = camera_settings or CAMERAS[camera].settings()
        self.rate_hz = rate_hz
        self.limiter = RateLimiter(rate_hz)
        # The arm's stamps against their receipt, over its samples of the last 100 ms (50 at
        # most). A simulated world's clock may run at half the host's, and stall and catch up:
        # over its last 50 samples, whatever their age, a frame taken after a 0.6 s stall was
        # put that far ahead of the arm's time, and fusion found no frame to pair with a
        # trigger (the emulated hardware profile on CI, 2026-12-21: no receiving act released).
        self.robot_clock = ClockMap(window=50, span_ns=ARM_CLOCK_SPAN_NS)
        self._camera_on_receipt = False
        self._lock = threading.Lock()
        self._intrinsics: dict[str, float] | None = None
        self._last_frame_stamp: int | None = None
        self._info_thread: threading.Thread | None = None
        self.frames = {"color": 0, "depth": 0}
        self.wrenches = 0
        self.arm: ArmSource | None = None
        self.camera: CameraSource | None = None

    def setup(self) -> None:
        self.joints = self.publisher(self.robot, "joint_states")
        self.color = self.publisher(self.robot, "camera/color")
        self.depth = self.publisher(self.robot, "camera/depth")
        self.info = self.publisher(self.robot, "camera/info")
        context = SourceContext(self.session, self.robot, self.rate_hz)
        self.arm = ARMS.create(self.arm_name, self.arm_settings, context)
        self.camera = CAMERAS.create(self.camera_name, self.camera_settings, context)
        # Only a camera without a clock needs the arm's: nothing is tracked for the others.
        self._camera_on_receipt = bool(getattr(self.camera, "stamps_on_receipt", False))
        self.arm.start(self._on_feedback, self._on_bad)
        if isinstance(self.arm, WrenchSource) and self.arm.has_wrench:  # a wrist F/T sensor
            self.wrench = self.publisher(self.robot, "wrench")
            self.arm.start_wrench(self._on_wrench, self._on_bad)
        self.camera.start(self._on_color, self._on_depth, self._on_bad)
        # Intrinsics are a request to the device: asked from a thread of our own, never
        # from inside a data callback.
        self._info_thread = threading.Thread(target=self._info_loop, name="camera-info")
        self._info_thread.start()

    def _on_bad(self, source: str, reason: str) -> None:
        self.counters.count_received()
        self.reject(source, "backend", reason)

    def _on_feedback(self, stamp_ns: int, actuators: list[Any]) -> None:
        self.counters.count_received()
        if self._camera_on_receipt:
            self.robot_clock.stamp(stamp_ns, time.time_ns())
        with self._lock:
            if not self.limiter.admit(stamp_ns):
                return
        try:
            fields = joint_state_fields(actuators)
        except FeedbackError as error:
            self.reject("arm/feedback", "feedback", str(error))
            return
        self.joints.publish(stamp_ns=stamp_ns, **fields)

    def _on_wrench(self, stamp_ns: int, force: np.ndarray, moment: np.ndarray) -> None:
        self.counters.count_received()
        self.wrench.publish(
            stamp_ns=stamp_ns,
            force=[float(v) for v in force],
            torque=[float(v) for v in moment],
            source="ft_sensor",
        )
        self.wrenches += 1

    def _robot_time(self, stamp_ns: int) -> int:
        """A camera frame's stamp on the robot's clock (PROTOCOL.md's ``stamp_ns``).

        A camera without a clock of its own (RTSP) stamps its frames at receipt on the
        host's clock; they are put on the arm's, the robot's, by the arm's feedback: its
        stamps against their receipt (a real Gen3's are host time already, so little
        moves; a simulated world's clock lags the host's on a loaded machine).
        """
        offset = self.robot_clock.offset_ns()
        if not self._camera_on_receipt or offset is None:
            return stamp_ns
        return stamp_ns - offset

    def _on_color(self, stamp_ns: int, rgb: np.ndarray) -> None:
        self.counters.count_received()
        stamp_ns = self._robot_time(stamp_ns)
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
        stamp_ns = self._robot_time(stamp_ns)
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
            if self.camera is None:
                continue
            try:
                intrinsics = self.camera.intrinsics()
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
        for source in (self.camera, self.arm):
            if source is not None:
                source.close()

    def status_extra(self) -> dict[str, Any]:
        return {
            "arm": self.arm_name,
            "camera": self.camera_name,
            "rate_hz": self.rate_hz,
            "frames": dict(self.frames),
            "wrenches": self.wrenches,
        }
