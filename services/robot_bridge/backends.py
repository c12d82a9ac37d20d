"""Where the arm's feedback and the camera's frames come from: the simulated lab or a Gen3.

A backend calls ``on_feedback(stamp_ns, actuators)``, ``on_color(stamp_ns, rgb)`` and
``on_depth(stamp_ns, depth_mm)`` as data arrives, and answers ``intrinsics()``.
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

FeedbackHandler = Callable[[int, list[Any]], None]
FrameHandler = Callable[[int, np.ndarray], None]
log = logging.getLogger("handover.robot_bridge")

KORTEX_INSTALL = (
    "the kortex backend needs Kinova's kortex_api, which is not on PyPI: download "
    "kortex_api-2.6.0.post3-py3-none-any.whl from Kinova's Kortex releases "
    "(github.com/Kinovarobotics/kortex, 'Download links'), then "
    "`.venv/bin/pip install kortex_api-2.6.0.post3-py3-none-any.whl protobuf==3.20.3`"
)


class BackendError(RuntimeError):
    pass


class Backend(Protocol):
    """What the bridge needs of a source of arm feedback and camera frames."""

    def start(
        self,
        on_feedback: FeedbackHandler,
        on_color: FrameHandler,
        on_depth: FrameHandler,
        on_bad: Callable[[str, str], None],
    ) -> None: ...

    def intrinsics(self) -> dict[str, float] | None: ...

    def close(self) -> None: ...


class SimBackend:
    """The simulated lab's hardware faces (``simhw/{robot}/…``, see sim/hardware.py)."""

    def __init__(self, session: zenoh.Session, robot: str) -> None:
        self.session = session
        self.prefix = f"simhw/{robot}"
        self._subscribers: list[Any] = []

    def start(
        self,
        on_feedback: FeedbackHandler,
        on_color: FrameHandler,
        on_depth: FrameHandler,
        on_bad: Callable[[str, str], None],
    ) -> None:
        def feedback(sample: zenoh.Sample) -> None:
            try:
                body = msgpack.unpackb(sample.payload.to_bytes())
                on_feedback(int(body["stamp_ns"]), list(body["actuators"]))
            except (ValueError, KeyError, TypeError, msgpack.UnpackException) as error:
                on_bad(str(sample.key_expr), f"feedback: {error!r}")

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
            ("arm/feedback", feedback),
            ("camera/color", frame(on_color, 3, "uint8")),
            ("camera/depth", frame(on_depth, 1, "<u2")),
        ):
            self._subscribers.append(
                self.session.declare_subscriber(f"{self.prefix}/{name}", callback)
            )

    def intrinsics(self) -> dict[str, float] | None:
        for reply in self.session.get(f"{self.prefix}/camera/intrinsics", timeout=2.0):
            if reply.ok is not None:
                body = json.loads(reply.ok.payload.to_bytes())
                return None if "error" in body else body
        return None

    def close(self) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()


def check_kortex_available() -> None:
    """Fail early, before any connection, when kortex_api is missing."""
    import importlib.util

    if importlib.util.find_spec("kortex_api") is None:
        raise BackendError(KORTEX_INSTALL)


class KortexBackend:
    """A real Gen3: BaseCyclic feedback over UDP 10001, the wrist camera over RTSP."""

    def __init__(self, ip: str, username: str, password: str, rate_hz: float) -> None:
        try:
            from kortex_api.autogen.client_stubs.BaseCyclicClientRpc import BaseCyclicClient
            from kortex_api.autogen.client_stubs.VisionConfigClientRpc import VisionConfigClient
            from kortex_api.autogen.messages import Session_pb2, VisionConfig_pb2
            from kortex_api.RouterClient import RouterClient
            from kortex_api.SessionManager import SessionManager
            from kortex_api.TCPTransport import TCPTransport
            from kortex_api.UDPTransport import UDPTransport
        except ImportError as error:
            raise BackendError(KORTEX_INSTALL) from error
        self.ip, self.rate_hz = ip, rate_hz
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._transports = []
        self._sessions = []
        routers = []
        for transport_type, port in ((TCPTransport, 10000), (UDPTransport, 10001)):
            transport = transport_type()
            transport.connect(ip, port)
            router = RouterClient(transport, lambda error: log.error("kortex: %s", error))
            session_info = Session_pb2.CreateSessionInfo()
            session_info.username, session_info.password = username, password
            session_info.session_inactivity_timeout = 60_000
            session_info.connection_inactivity_timeout = 2_000
            manager = SessionManager(router)
            manager.CreateSession(session_info)
            self._transports.append(transport)
            self._sessions.append(manager)
            routers.append(router)
        self._cyclic = BaseCyclicClient(routers[1])
        self._vision = VisionConfigClient(routers[0])
        self._vision_pb2 = VisionConfig_pb2

    def start(
        self,
        on_feedback: FeedbackHandler,
        on_color: FrameHandler,
        on_depth: FrameHandler,
        on_bad: Callable[[str, str], None],
    ) -> None:
        def poll_feedback() -> None:
            period = 1.0 / self.rate_hz
            next_due = time.monotonic()
            while not self._stop.is_set():
                try:
                    feedback = self._cyclic.RefreshFeedback()
                    on_feedback(time.time_ns(), list(feedback.actuators))
                except Exception as error:  # the arm's link: report, keep polling
                    on_bad("kortex/feedback", repr(error))
                next_due += period
                self._stop.wait(max(0.0, next_due - time.monotonic()))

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

        for target, args in (
            (poll_feedback, ()),
            (stream, (f"rtsp://{self.ip}/color", on_color, False)),
            (stream, (f"rtsp://{self.ip}/depth", on_depth, True)),
        ):
            thread = threading.Thread(target=target, args=args, daemon=True)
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
        for manager in self._sessions:
            manager.CloseSession()
        for transport in self._transports:
            transport.disconnect()
