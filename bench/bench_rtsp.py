"""The Gen3 camera's RTSP path, one frame's latency: the emulator's push to the bridge's receipt.

``handover emulate gen3-vision`` (sim/gen3_vision.py: H.264 through gst-rtsp-server) serves
frames that carry their index in eight black or white blocks; the bridge's reader
(services/robot_bridge/gst.py's ``RtspStream``: rtspsrc, avdec_h264, appsink) decodes each
one, reads the index back and takes its wall-clock receipt against the push. A new frame
every 1/15 s, as the world renders them in the emulated hardware profile. The first second
is left out (the stream's start).

This is the path a frame's receipt stamp rests on: what it costs here is what the bridge
cannot see of a frame's age (it subtracts a fixed 30 ms).

Run: .venv/bin/python -m bench.bench_rtsp [--seconds 20]
"""

import argparse
import threading
import time

import numpy as np

from bench._harness import result
from services.robot_bridge.gst import RtspStream
from services.robot_bridge.registration import Pinhole
from sim.gen3_vision import Gen3VisionEmulator

COLOR = Pinhole(424, 240, 216.5, 216.5, 211.5, 119.5)  # the emulated profile's stream
FRAME_RATE = 15
BLOCK = 50  # pixels a bit's block is wide; 8 bits fit 400 of the 424 columns


class IndexedFrames:
    """A new frame every 1/FRAME_RATE s, its index mod 256 in blocks; the push time of each."""

    def __init__(self) -> None:
        self.pushed_ns: dict[int, int] = {}
        self._count = 0
        self._last: tuple[np.ndarray, np.ndarray] | None = None
        self._last_at = 0.0
        self._lock = threading.Lock()

    def __call__(self) -> tuple[np.ndarray, np.ndarray]:
        now = time.monotonic()
        with self._lock:
            if self._last is None or now - self._last_at >= 1 / FRAME_RATE:
                index = self._count % 256
                self._count += 1
                rgb = np.zeros((COLOR.height, COLOR.width, 3), np.uint8)
                for bit in range(8):
                    if index >> bit & 1:
                        rgb[:40, bit * BLOCK : (bit + 1) * BLOCK] = 255
                depth = np.full((COLOR.height, COLOR.width), 800, np.uint16)
                self.pushed_ns[index] = time.time_ns()
                self._last, self._last_at = (rgb, depth), now
            return self._last


def index_of(rgb: np.ndarray) -> int:
    return sum(1 << bit for bit in range(8) if rgb[20, bit * BLOCK + BLOCK // 2].mean() > 128)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    args = parser.parse_args()
    frames = IndexedFrames()
    emulator = Gen3VisionEmulator(frames, COLOR, (COLOR.width, COLOR.height), port=0)
    latencies_ms: list[float] = []
    bad: list[str] = []
    started = time.monotonic()

    def on_color(_stamp: int, rgb: np.ndarray) -> None:
        received = time.time_ns()
        pushed = frames.pushed_ns.get(index_of(rgb))
        if pushed is not None and time.monotonic() - started > 1.0:
            latencies_ms.append((received - pushed) / 1e6)

    stream = RtspStream(
        f"rtsp://127.0.0.1:{emulator.port}/color", "color", on_color, lambda _u, r: bad.append(r)
    )
    try:
        time.sleep(args.seconds)
    finally:
        stream.close()
        emulator.close()
    if not latencies_ms:
        raise SystemExit(f"no frame came through RTSP ({bad[:3]})")
    p50, p90, p99 = np.percentile(latencies_ms, [50, 90, 99])
    print(
        f"{len(latencies_ms)} frames, push → receipt p50 {p50:.1f} ms, p90 {p90:.1f}, p99 {p99:.1f}"
    )
    result(
        frames=len(latencies_ms),
        p50_ms=round(float(p50), 1),
        p90_ms=round(float(p90), 1),
        p99_ms=round(float(p99), 1),
        bad=len(bad),
    )


if __name__ == "__main__":
    main()
