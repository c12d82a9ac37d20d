"""The Gen3 vision module's RTSP server, over the simulated world's wrist camera.

``handover emulate gen3-vision`` serves ``rtsp://HOST:PORT/color`` (H.264) and ``/depth``
(raw GRAY16_LE millimetres over ``rtpgstpay``), through gst-rtsp-server, in the formats
the real module sends (HARDWARE.md §3). The world renders depth registered to its colour
camera; a real module's depth comes from a sensor of its own beside the colour one, so the
emulator re-projects it into such a sensor (``DEPTH_OFFSET_M`` in colour's optical frame, the
colour lens at ``--depth-size``), and writes the calibration a lab would read from the arm
(``--calibration PATH``, JSON: both sensors' intrinsics and the depth-to-colour
extrinsics), for the bridge's ``--kortex-calibration``.
"""

import json
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from services.robot_bridge.gst import load_gstreamer
from services.robot_bridge.registration import Pinhole, register_depth

DEPTH_OFFSET_M = np.array([-0.0195, -0.005, 0.0])  # as the ROS drivers' static transform
FPS = 30
# A live source that drops its oldest frame rather than queue: a slow encoder never delays.
APPSRC = (
    "appsrc name=src is-live=true format=time do-timestamp=true max-buffers=1 leaky-type=downstream"
)
Frames = Callable[[], tuple[np.ndarray, np.ndarray] | None]  # (rgb, depth mm in colour's)


def calibration(color: Pinhole, depth: Pinhole) -> dict[str, Any]:
    return {
        "color": vars(color),
        "depth": vars(depth),
        "rotation": np.eye(3).tolist(),
        "translation_m": DEPTH_OFFSET_M.tolist(),
    }


class Gen3VisionEmulator:
    def __init__(
        self,
        frames: Frames,
        color: Pinhole,
        depth_size: tuple[int, int],
        port: int = 8554,
        host: str = "127.0.0.1",
    ) -> None:
        self.Gst = load_gstreamer()
        import gi

        gi.require_version("GstRtspServer", "1.0")
        from gi.repository import GLib, GstRtspServer

        self.frames, self.color = frames, color
        self.depth = color.scaled_to(*depth_size)
        self.pushed = {"color": 0, "depth": 0}
        self._last: np.ndarray | None = None
        self._sources: dict[str, list[Any]] = {"color": [], "depth": []}
        self._lock = threading.Lock()
        self.server = GstRtspServer.RTSPServer()
        self.server.set_address(host)
        self.server.set_service(str(port))
        mounts = self.server.get_mount_points()
        for kind, launch in (
            (
                "color",
                f"{APPSRC} "
                f"caps=video/x-raw,format=RGB,width={color.width},height={color.height},"
                f"framerate={FPS}/1 ! videoconvert ! video/x-raw,format=I420 ! "
                "x264enc tune=zerolatency speed-preset=ultrafast key-int-max=15 ! "
                "rtph264pay name=pay0 pt=96 config-interval=1",
            ),
            (
                "depth",
                f"{APPSRC} "
                f"caps=video/x-raw,format=GRAY16_LE,width={self.depth.width},"
                f"height={self.depth.height},framerate={FPS}/1 ! rtpgstpay name=pay0 pt=96",
            ),
        ):
            factory = GstRtspServer.RTSPMediaFactory()
            factory.set_launch(f"( {launch} )")
            factory.set_shared(True)
            factory.connect("media-configure", self._configured, kind)
            mounts.add_factory(f"/{kind}", factory)
        self.server.attach(None)
        self.port = int(self.server.get_bound_port())
        self._loop = GLib.MainLoop()
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._loop.run, name="rtsp-server", daemon=True),
            threading.Thread(target=self._feed, name="rtsp-feed", daemon=True),
        ]
        for thread in self._threads:
            thread.start()

    def _configured(self, _factory: Any, media: Any, kind: str) -> None:
        source = media.get_element().get_child_by_name("src")
        with self._lock:
            self._sources[kind].append(source)

    def unregistered(self, depth_mm: np.ndarray) -> np.ndarray:
        """The world's depth (in colour's geometry) as the depth sensor beside it sees it."""
        return register_depth(depth_mm, self.color, self.depth, np.eye(3), -DEPTH_OFFSET_M)

    def _feed(self) -> None:
        Gst = self.Gst  # noqa: N806 (the binding's own name)
        while not self._stop.wait(1.0 / FPS):
            with self._lock:
                wanted = any(self._sources.values())
            if not wanted:
                continue
            got = self.frames()
            if got is None or got[0] is self._last:
                continue  # no new frame from the world: none is sent twice
            rgb, depth_mm = got
            self._last = rgb
            for kind, frame in (("color", rgb), ("depth", self.unregistered(depth_mm))):
                data = np.ascontiguousarray(frame).tobytes()
                with self._lock:
                    sources = list(self._sources[kind])
                for source in sources:
                    result = source.emit("push-buffer", Gst.Buffer.new_wrapped(data))
                    if result == Gst.FlowReturn.OK:
                        self.pushed[kind] += 1
                    elif result == Gst.FlowReturn.FLUSHING:  # its client left
                        with self._lock:
                            self._sources[kind].remove(source)

    def write_calibration(self, path: Path) -> None:
        path.write_text(json.dumps(calibration(self.color, self.depth), indent=2))

    def close(self) -> None:
        self._stop.set()
        self._loop.quit()
        for thread in self._threads:
            thread.join(timeout=2)
