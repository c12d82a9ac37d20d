"""Camera sources: where the colour and depth frames come from, picked by name (``--camera``).

A :class:`CameraSource` calls ``on_color(stamp_ns, rgb)`` (H×W×3 uint8) and
``on_depth(stamp_ns, depth_mm)`` (H×W uint16) as frames arrive, ``on_bad(source, reason)``
for what it could not read, and answers ``intrinsics()`` (a dict of width, height, fx,
fy, cx, cy, depth_scale, or None while unknown). Backends: ``none`` (no camera), ``sim``
(the simulated lab's ``simhw/{robot}/camera/…``), ``kortex`` (the Gen3's wrist vision
module: RTSP colour and depth through GStreamer, its calibration through Kortex's
VisionConfig) and
``realsense`` (:mod:`.realsense`).
"""

import json
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import msgpack
import numpy as np
import zenoh

from common.flags import setting
from common.registry import BackendError, NoSettings, Registry
from services.robot_bridge.arms import (
    KORTEX_INSTALL,
    BadHandler,
    KortexConfig,
    KortexSession,
    prepare_kortex_import,
)
from services.robot_bridge.gst import RtspStream, load_gstreamer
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
@dataclass(frozen=True)
class KortexCameraConfig(KortexConfig):
    """The arm's address and login, and what only its camera needs."""

    rtsp_port: int = setting(554, "the vision module's RTSP port", env="KORTEX_RTSP_PORT")
    calibration: str = setting(
        "",
        "a JSON calibration (colour and depth intrinsics, depth-to-colour extrinsics) to use "
        "instead of the arm's own",
        env="KORTEX_CALIBRATION",
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0 < self.rtsp_port < 65536:
            raise ValueError(f"an RTSP port is 1–65535, not {self.rtsp_port}")


def read_calibration(path: str) -> tuple[Pinhole, Pinhole, np.ndarray, np.ndarray]:
    try:
        body = json.loads(Path(path).read_text())
        return (
            Pinhole(**body["color"]), Pinhole(**body["depth"]),
            np.array(body["rotation"], float).reshape(3, 3),
            np.array(body["translation_m"], float).reshape(3),
        )  # fmt: skip
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise BackendError(f"cannot read the camera calibration {path}: {error!r}") from error


def _size_of(found: Any, pb2: Any) -> tuple[int, int]:
    """An IntrinsicParameters' image size: its ``resolution`` (the API's 2.x enum), or the
    ``width`` and ``height`` that older releases of the message carried."""
    if getattr(found, "width", 0) and getattr(found, "height", 0):
        return int(found.width), int(found.height)
    name = pb2.Resolution.Name(found.resolution)  # RESOLUTION_1280x720
    width, _, height = name.removeprefix("RESOLUTION_").partition("x")
    if not (width.isdigit() and height.isdigit()):
        raise BackendError(f"the vision module reports no resolution ({name})")
    return int(width), int(height)


def vision_calibration(
    devices: Any, vision: Any, pb2: Any, vision_type: int
) -> tuple[Pinhole, Pinhole, np.ndarray, np.ndarray]:
    """(colour, depth, rotation, translation m) from a Gen3's vision module, as Kinova's
    examples read them (500-Gen3_vision_configuration): the module's device id from
    DeviceManager's ``ReadAllDevices``, then each sensor's ``GetIntrinsicParameters`` and
    the depth-to-colour ``GetExtrinsicParameters``, each with that id."""
    handles = devices.ReadAllDevices().device_handle
    ids = [h.device_identifier for h in handles if h.device_type == vision_type]
    if not ids:
        raise BackendError("no vision module among the arm's devices")
    device_id = ids[0]

    def pinhole(sensor_kind: int) -> Pinhole:
        sensor = pb2.SensorIdentifier()
        sensor.sensor = sensor_kind
        found = vision.GetIntrinsicParameters(sensor, device_id)
        width, height = _size_of(found, pb2)
        return Pinhole(
            width, height, float(found.focal_length_x), float(found.focal_length_y),
            float(found.principal_point_x), float(found.principal_point_y),
        )  # fmt: skip

    color, depth = pinhole(pb2.SENSOR_COLOR), pinhole(pb2.SENSOR_DEPTH)
    extrinsics = vision.GetExtrinsicParameters(device_id)
    rows = (extrinsics.rotation.row1, extrinsics.rotation.row2, extrinsics.rotation.row3)
    rotation = np.array([[r.column1, r.column2, r.column3] for r in rows], float)
    move = extrinsics.translation
    translation = np.array([move.t_x, move.t_y, move.t_z], float)
    log.info("vision module %d: colour %s, depth %s, t %s m", device_id, color, depth, translation)
    return color, depth, rotation, translation


class KortexCamera:
    """The Gen3's wrist camera: RTSP colour and depth through GStreamer (gst.py), depth
    registered to colour before it is published.

    The calibration (both sensors' intrinsics and the depth-to-colour extrinsics) is
    ``--kortex-calibration``'s, or read once from the vision module through Kortex (its
    device id from DeviceManager), or, when neither can be had, Kinova's published defaults
    with a warning (registration.py).
    """

    stamps_on_receipt = True  # RTSP frames carry no clock of the camera's

    def __init__(self, config: KortexCameraConfig) -> None:
        self.url = f"rtsp://{config.ip}:{config.rtsp_port}"
        self._streams: list[RtspStream] = []
        self._color_size: tuple[int, int] | None = None
        self._session: KortexSession | None = None
        load_gstreamer()  # fail at start-up, not in the first frame
        if config.calibration:
            self.color_k, self.depth_k, self.rotation, self.translation = read_calibration(
                config.calibration
            )
            log.info("camera calibration from %s", config.calibration)
            return
        prepare_kortex_import()
        try:
            from kortex_api.autogen.client_stubs.DeviceManagerClientRpc import (
                DeviceManagerClient,
            )
            from kortex_api.autogen.client_stubs.VisionConfigClientRpc import VisionConfigClient
            from kortex_api.autogen.messages import DeviceConfig_pb2, VisionConfig_pb2
        except ImportError:
            log.warning("kortex_api is missing: %s", KORTEX_INSTALL)
            self.color_k, self.depth_k = GEN3_COLOR, GEN3_DEPTH
            self.rotation, self.translation = GEN3_DEPTH_TO_COLOR
            log.warning("the camera is registered with Kinova's published calibration")
            return
        self._session = KortexSession(config, 10000)
        try:
            found = vision_calibration(
                DeviceManagerClient(self._session.router),
                VisionConfigClient(self._session.router),
                VisionConfig_pb2,
                DeviceConfig_pb2.VISION,
            )
        except Exception as error:  # any failure of the device's calls: the defaults
            log.warning(
                "the vision module's calibration could not be read (%r): Kinova's published "
                "defaults are used, and depth registered with them",
                error,
            )
            found = (GEN3_COLOR, GEN3_DEPTH, *GEN3_DEPTH_TO_COLOR)
        self.color_k, self.depth_k, self.rotation, self.translation = found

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

        self._streams = [
            RtspStream(f"{self.url}/color", "color", color, on_bad),
            RtspStream(f"{self.url}/depth", "depth", depth, on_bad),
        ]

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
        for stream in self._streams:
            stream.close()
        if self._session is not None:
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
    "the Gen3's wrist vision module (RTSP through GStreamer, VisionConfig on TCP 10000)",
    KortexCameraConfig,
    lambda config, _context: KortexCamera(config),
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
