"""``handover loadgen``: synthetic, schema-valid traffic for testing a deployment.

Publishes, for each of ``--robots`` robots, joint states at ``--joint-rate`` and colour
(JPEG) and depth (16UC1) frames at ``--camera-rate``, on the keys the real bridge uses.
Frames come from a small pre-rendered pool, so the generator itself stays cheap; every
message is still a distinct, validated payload. ``--manifest FILE`` writes one JSON line per
message sent (key, seq, sha256 of the payload), so a test can prove nothing was lost or
altered downstream.
"""

import hashlib
import json
import math
import time
from pathlib import Path
from typing import IO, Any

import cv2
import numpy as np

from common import schemas
from common.process import parse_service_arguments, service_argument_parser
from common.service import Service

FRAME_POOL = 8


def make_frames(
    width: int, height: int, count: int, seed: int = 0
) -> tuple[list[bytes], list[bytes]]:
    """``count`` JPEG colour frames and 16UC1 depth frames with moving structure."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width]
    colours, depths = [], []
    for i in range(count):
        cx, cy = width * (0.3 + 0.4 * i / count), height / 2
        blob = np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * (0.1 * width) ** 2))
        image = np.stack([blob * 200, xx / width * 255, yy / height * 255], axis=-1)
        image = (image + rng.normal(0, 4, image.shape)).clip(0, 255).astype(np.uint8)
        ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 85])
        if not ok:
            raise RuntimeError("OpenCV could not encode a JPEG frame")
        colours.append(jpeg.tobytes())
        depth = (400 - 150 * blob + rng.normal(0, 2, blob.shape)).clip(0, 65535)
        depths.append(depth.astype("<u2").tobytes())
    return colours, depths


class LoadGenerator(Service):
    def __init__(
        self,
        robots: list[str],
        settings: Any,
        *,
        joint_rate: float,
        camera_rate: float,
        width: int,
        height: int,
        duration_s: float,
        manifest: IO[str] | None = None,
    ) -> None:
        super().__init__("loadgen", robots, settings)
        self.joint_rate = joint_rate
        self.camera_rate = camera_rate
        self.width, self.height = width, height
        self.duration_s = duration_s
        self.manifest = manifest
        self.colours, self.depths = (
            make_frames(width, height, FRAME_POOL) if camera_rate > 0 else ([], [])
        )
        self.sent = 0

    def setup(self) -> None:
        self.streams = {
            robot: {
                topic: self.publisher(robot, topic)
                for topic in ("joint_states", "camera/color", "camera/depth")
            }
            for robot in self.robots
        }

    def _send(self, robot: str, topic: str, **fields: Any) -> None:
        message = self.streams[robot][topic].publish(**fields)
        self.sent += 1
        if self.manifest is not None:
            digest = hashlib.sha256(schemas.encode(message)).hexdigest()
            key = self.streams[robot][topic].key
            self.manifest.write(json.dumps({"key": key, "seq": message.seq, "sha256": digest}))
            self.manifest.write("\n")

    def loop(self) -> None:
        start = time.monotonic()
        joint_period = 1.0 / self.joint_rate if self.joint_rate > 0 else math.inf
        camera_period = 1.0 / self.camera_rate if self.camera_rate > 0 else math.inf
        next_joint = start if self.joint_rate > 0 else math.inf
        next_camera = start if self.camera_rate > 0 else math.inf
        frame = 0
        while not self.stop_event.is_set():
            now = time.monotonic()
            if now - start >= self.duration_s:
                break
            if now >= next_joint:
                stamp = time.time_ns()
                t = now - start
                position = [0.1 * math.sin(t + j) for j in range(7)]
                for robot in self.robots:
                    self._send(
                        robot,
                        "joint_states",
                        stamp_ns=stamp,
                        name=list(schemas.JOINT_NAMES),
                        position=position,
                        velocity=[0.0] * 7,
                        effort=[p * 10 for p in position],
                    )
                next_joint += joint_period
            if now >= next_camera:
                stamp = time.time_ns()
                colour, depth = self.colours[frame % FRAME_POOL], self.depths[frame % FRAME_POOL]
                for robot in self.robots:
                    self._send(
                        robot,
                        "camera/color",
                        stamp_ns=stamp,
                        format="jpeg",
                        width=self.width,
                        height=self.height,
                        data=colour,
                    )
                    self._send(
                        robot,
                        "camera/depth",
                        stamp_ns=stamp,
                        width=self.width,
                        height=self.height,
                        encoding="16UC1",
                        data=depth,
                    )
                frame += 1
                next_camera += camera_period
            wait = min(next_joint, next_camera) - time.monotonic()
            if wait > 0:
                time.sleep(wait)
        self.log.info("sent %d messages in %.2f s", self.sent, time.monotonic() - start)


def main(argv: list[str] | None = None) -> int:
    parser = service_argument_parser("loadgen", __doc__.split("\n\n")[0])
    parser.add_argument("--robots", type=int, default=0, help="N robots loadgen-0…N-1")
    parser.add_argument("--joint-rate", type=float, default=1000.0, metavar="HZ")
    parser.add_argument("--camera-rate", type=float, default=30.0, metavar="HZ")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--duration", type=float, default=10.0, metavar="S")
    parser.add_argument("--manifest", type=Path, help="write one JSON line per message sent")
    args, robots, settings = parse_service_arguments(parser, argv)
    if args.robots:
        robots = [f"loadgen-{i}" for i in range(args.robots)]
    manifest = open(args.manifest, "w", encoding="utf-8") if args.manifest else None  # noqa: SIM115
    try:
        generator = LoadGenerator(
            robots,
            settings,
            joint_rate=args.joint_rate,
            camera_rate=args.camera_rate,
            width=args.width,
            height=args.height,
            duration_s=args.duration,
            manifest=manifest,
        )
        return generator.run()
    finally:
        if manifest is not None:
            manifest.close()
