"""The Gen3 vision module's RTSP streams through GStreamer (HARDWARE.md §3).

Colour is H.264 (``rtph264depay ! avdec_h264 ! videoconvert`` to RGB); depth is raw
GRAY16_LE millimetres over ``rtpgstdepay``, which OpenCV's FFmpeg backend cannot read. Both
go through ``rtspsrc … latency=30`` as Kinova's ROS driver sets it, into an ``appsink``;
the frame size is the negotiated caps'. GStreamer's Python binding is Debian's
``python3-gi`` (with ``gir1.2-gstreamer-1.0``, ``gstreamer1.0-plugins-{base,good,bad}``,
``gstreamer1.0-libav``; ``scripts/setup`` and the image install them): when the
interpreter does not see it, Debian's ``dist-packages`` is added to the path for it.
"""

import logging
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from common.registry import BackendError

DEBIAN_DIST_PACKAGES = "/usr/lib/python3/dist-packages"
GSTREAMER_INSTALL = (
    "the Gen3's camera needs GStreamer: apt-get install python3-gi gir1.2-gstreamer-1.0 "
    "gstreamer1.0-plugins-base gstreamer1.0-plugins-good gstreamer1.0-plugins-bad "
    "gstreamer1.0-libav (scripts/setup does it)"
)
# rtspsrc's jitter buffer, as Kinova's ROS driver sets it; frames carry no clock of the
# camera's, so each is stamped at receipt less this (an estimate, not a measurement).
RTSP_LATENCY_MS = 30
PIPELINES = {
    "color": "rtspsrc location={url} latency={latency} ! rtph264depay ! avdec_h264 ! "
    "videoconvert ! video/x-raw,format=RGB ! appsink name=sink sync=false max-buffers=2 drop=true",
    "depth": "rtspsrc location={url} latency={latency} ! rtpgstdepay ! "
    "video/x-raw,format=GRAY16_LE ! appsink name=sink sync=false max-buffers=2 drop=true",
}
log = logging.getLogger("handover.robot_bridge")
_LOADING = threading.Lock()


def load_gstreamer() -> Any:
    """``Gst``, initialised; BackendError with how to install it when it is not there."""
    try:
        import gi
    except ImportError:
        sys.path.append(DEBIAN_DIST_PACKAGES)
        try:
            import gi
        except ImportError as error:
            raise BackendError(GSTREAMER_INSTALL) from error
    try:
        gi.require_version("Gst", "1.0")
        from gi.repository import Gst
    except (ImportError, ValueError) as error:
        raise BackendError(f"{GSTREAMER_INSTALL} ({error})") from error
    with _LOADING:
        Gst.init(None)
        # PyGObject fills a type's attributes on first use, and a stream's thread that met
        # another filling Gst.State saw none ("type object 'State' has no attribute
        # 'PLAYING'", the bridge's colour stream dead from its start, 2026-12-22): the ones
        # the streams use are filled here, on the thread that makes them.
        _ = (Gst.State.PLAYING, Gst.State.NULL, Gst.MessageType.ERROR, Gst.MessageType.EOS)
        _ = (Gst.MSECOND, Gst.FlowReturn.OK, Gst.FlowReturn.FLUSHING)
    return Gst


def frame_of(sample: Any, kind: str) -> np.ndarray:
    """One appsink sample as an H × W × 3 uint8 (colour) or H × W uint16 (depth) array."""
    structure = sample.get_caps().get_structure(0)
    width, height = structure.get_value("width"), structure.get_value("height")
    buffer = sample.get_buffer()
    data = buffer.extract_dup(0, buffer.get_size())
    if kind == "color":
        stride = len(data) // height  # GStreamer pads RGB rows to 4 bytes
        return (
            np.frombuffer(data, np.uint8)
            .reshape(height, stride)[:, : width * 3]
            .reshape(height, width, 3)
            .copy()
        )
    return np.frombuffer(data, "<u2").reshape(height, width).astype(np.uint16)


class RtspStream:
    """One RTSP stream on a thread: each frame to ``handler(stamp_ns, frame)``."""

    def __init__(
        self,
        url: str,
        kind: str,
        handler: Callable[[int, np.ndarray], None],
        on_bad: Callable[[str, str], None],
    ) -> None:
        self.Gst = load_gstreamer()
        self.url, self.kind, self.handler, self.on_bad = url, kind, handler, on_bad
        self.frames = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"rtsp-{kind}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self._play()
            except Exception as error:  # whatever ended this try, the stream tries again
                self.on_bad(self.url, f"the stream failed: {error!r}")
            self._stop.wait(0.5)  # the camera went away: try again

    def _play(self) -> None:
        """One pipeline, from its start to the stream's end, an error or close."""
        Gst = self.Gst  # noqa: N806 (the binding's own name)
        pipeline = Gst.parse_launch(
            PIPELINES[self.kind].format(url=self.url, latency=RTSP_LATENCY_MS)
        )
        try:
            sink, bus = pipeline.get_by_name("sink"), pipeline.get_bus()
            pipeline.set_state(Gst.State.PLAYING)
            while not self._stop.is_set():
                message = bus.pop_filtered(Gst.MessageType.ERROR | Gst.MessageType.EOS)
                if message is not None:
                    why = "the stream ended"
                    if message.type == Gst.MessageType.ERROR:
                        why = message.parse_error()[0].message
                    self.on_bad(self.url, why)
                    return
                sample = sink.emit("try-pull-sample", 100 * Gst.MSECOND)
                if sample is None:
                    continue
                stamp = time.time_ns() - RTSP_LATENCY_MS * 1_000_000
                try:
                    frame = frame_of(sample, self.kind)
                except ValueError as error:
                    self.on_bad(self.url, f"a frame of the wrong size: {error}")
                    continue
                self.frames += 1
                try:
                    self.handler(stamp, frame)
                except Exception as error:  # a bug downstream must not end the stream
                    self.on_bad(self.url, f"the frame's handler failed: {error!r}")
        finally:
            pipeline.set_state(Gst.State.NULL)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=3)
