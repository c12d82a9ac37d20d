"""The fingertip_detector service: camera frames in, fingertips and the grasp verdict out."""

import functools
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from common import keys, schemas
from common.counters import RollingStats, Seen, StampRule
from common.objects import CATALOGUE, DEFAULT_OBJECT, held_object
from common.service import Service
from common.session import ZenohSettings
from common.sync import Pair, PairMatcher
from common.vocabulary import HOLDING_GRASPS, Grasp
from services.fingertip_detector.detector import DEFAULT_MODEL, frame_points, load_detector
from services.fingertip_detector.grasp_rule import THUMB

PAIR_TOLERANCE_MS = 10.0  # colour and depth of one instant (registered streams: ~0)
GRASPS = HOLDING_GRASPS
# Frames of one stream that may wait for their twin of the other: half a second at 30 fps.
PAIR_BUFFER = 16


def draw_detections(rgb: np.ndarray, boxes: np.ndarray, verdict: bool) -> bytes:
    """The frame with its boxes (thumb red, fingers green) and the verdict, as JPEG."""
    image = np.ascontiguousarray(rgb[:, :, ::-1])
    for x0, y0, x1, y1, score, label in boxes:
        colour = (0, 0, 255) if int(label) == THUMB else (0, 200, 0)
        cv2.rectangle(image, (int(x0), int(y0)), (int(x1), int(y1)), colour, 1)
        cv2.putText(
            image, f"{score:.2f}", (int(x0), int(y0) - 2), cv2.FONT_HERSHEY_PLAIN, 0.8, colour
        )
    text, colour = ("grasped", (0, 200, 0)) if verdict else ("not grasped", (0, 0, 255))
    cv2.putText(image, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1)
    ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 80])
    if not ok:
        raise RuntimeError("JPEG encoding of the debug image failed")
    return jpeg.tobytes()


@dataclass
class Frame:
    """One robot's checked frame, between decoding and detection."""

    robot: str
    stamp_ns: int
    rgb: np.ndarray
    depth_mm: np.ndarray | None
    intrinsics: tuple[float, float, float, float] | None
    depth_scale: float
    prepare_ms: float
    detect_ms: float = 0.0


class FingertipService(Service):
    def __init__(
        self,
        robots: list[str],
        settings: ZenohSettings,
        *,
        model_path: Path = DEFAULT_MODEL,
        detector: str = "ssd",
        grasp: str = Grasp.POWER,
        held: str = DEFAULT_OBJECT,
        pair_tolerance_ms: float = PAIR_TOLERANCE_MS,
        debug_image: bool = False,
        score_threshold: float | None = None,
    ) -> None:
        super().__init__("fingertip_detector", robots, settings)
        if grasp not in GRASPS:
            raise ValueError(f"grasp {grasp!r} must be one of {', '.join(GRASPS)}")
        self.detector = load_detector(detector, model_path, score_threshold)
        self.debug_image = debug_image
        self.grasp = dict.fromkeys(robots, grasp)
        held_object(held)  # an unknown name fails here, not on the first frame
        # What each robot's hand holds (sets the planes); None: a name the catalogue lacks,
        # so no plane is known and no frame can show a grasp.
        self.held: dict[str, str | None] = dict.fromkeys(robots, held)
        self.matchers = {
            r: PairMatcher[schemas.Message](int(pair_tolerance_ms * 1e6), PAIR_BUFFER)
            for r in robots
        }
        self.info: dict[str, schemas.CameraInfo] = {}
        self.slots: dict[str, Pair | None] = dict.fromkeys(robots)
        self.last_published: dict[str, int] = {}
        self.lock = threading.Lock()
        self.frame_ready = threading.Event()
        self.frames = 0
        self.dropped = 0  # paired frames overtaken by a newer one before they were processed
        self.grasped_frames = 0
        self.process_ms = RollingStats()  # per frame: decode, its share of the batch, publish
        self.batches = 0
        self.batched_frames = 0

    # ---- input ------------------------------------------------------------------------------
    def setup(self) -> None:
        self.fingertip_pubs = {r: self.publisher(r, "fingertips") for r in self.robots}
        self.debug_pubs = (
            {r: self.publisher(r, "fingertips/debug") for r in self.robots}
            if self.debug_image
            else {}
        )
        for robot in self.robots:
            for stream, topic in enumerate(("camera/color", "camera/depth")):
                self.subscribe(
                    keys.topic_key(robot, topic),
                    functools.partial(self._on_image, robot, stream),
                    stamp_rule=StampRule.UNCHECKED,
                )
            self.subscribe(
                keys.topic_key(robot, "camera/info"),
                functools.partial(self._on_info, robot),
                stamp_rule=StampRule.UNCHECKED,
            )
            self.subscribe(
                keys.topic_key(robot, "gripper/state"),
                functools.partial(self._on_gripper, robot),
                stamp_rule=StampRule.UNCHECKED,
            )

    def _on_gripper(self, robot: str, key: str, state: schemas.GripperState) -> None:
        if state.grasp in GRASPS:
            self.grasp[robot] = state.grasp
        if state.object in CATALOGUE:
            self.held[robot] = state.object
        else:
            self.held[robot] = None
            self.reject(key, "invalid", f"unknown object {state.object!r}: no grasp is seen")

    def _on_info(self, robot: str, _key: str, info: schemas.CameraInfo) -> None:
        self.info[robot] = info

    def _on_image(self, robot: str, stream: int, key: str, message: schemas.Message) -> None:
        seen = self.take_sample(key, message)
        if seen is None:
            return
        with self.lock:
            if seen is Seen.RESTARTED:
                # A replay started over, or the camera driver restarted: a new stream.
                self.log.info("%s restarted (seq 0, clock back)", key)
                self.matchers[robot].restart(stream, message.stamp_ns)
                self.last_published.pop(robot, None)
            pair = self.matchers[robot].push(stream, message.stamp_ns, message)
            if pair is None:
                return
            if self.slots[robot] is not None:
                self.dropped += 1  # always the newest frame: the older one is stale now
            self.slots[robot] = pair
        self.frame_ready.set()

    # ---- work -------------------------------------------------------------------------------
    def loop(self) -> None:
        while not self.stop_event.is_set():
            if not self.frame_ready.wait(0.2):
                continue
            self.frame_ready.clear()
            ready: list[tuple[str, Pair]] = []
            with self.lock:
                for robot in self.robots:
                    pair, self.slots[robot] = self.slots[robot], None
                    if pair is not None:
                        ready.append((robot, pair))
            frames = [f for f in (self._guarded(self._prepare, *item) for item in ready) if f]
            if not frames:
                continue
            # One forward pass over every robot's newest frame: batching is what lets one
            # detector serve several cameras.
            try:
                started = time.perf_counter()
                found = self.detector.batch([f.rgb for f in frames])
                share_ms = (time.perf_counter() - started) * 1e3 / len(frames)
            except Exception as error:
                self.counters.note_error(f"detection failed: {error!r}")
                self.log.exception("detecting on %d frames failed", len(frames))
                continue
            self.batches += 1
            self.batched_frames += len(frames)
            for frame, boxes in zip(frames, found, strict=True):
                frame.detect_ms = share_ms
                self._guarded(self._finish, frame, boxes)

    def _guarded(self, step: Any, *args: Any) -> Any:
        robot = args[0].robot if isinstance(args[0], Frame) else args[0]
        try:
            return step(*args)
        except Exception as error:
            self.counters.note_error(f"{robot}: frame failed: {error!r}")
            self.log.exception("processing a frame of %s failed", robot)
            return None

    def _prepare(self, robot: str, pair: Pair) -> "Frame | None":
        """The decoded, checked frame of a colour–depth pair, or None (counted) if refused."""
        started = time.perf_counter()
        colour, depth = pair.first, pair.second
        key = keys.topic_key(robot, "camera/color")
        if pair.stamp_ns <= self.last_published.get(robot, -1):
            self.reject(key, "stamp", f"frame {pair.stamp_ns} is not newer than the last one")
            return None
        rgb = cv2.imdecode(np.frombuffer(colour.data, np.uint8), cv2.IMREAD_COLOR)
        if rgb is None:
            self.reject(key, "undecodable", f"{colour.format} data of {len(colour.data)} bytes")
            return None
        rgb = np.ascontiguousarray(rgb[:, :, ::-1])
        if rgb.shape[:2] != (colour.height, colour.width):
            self.reject(
                key,
                "invalid",
                f"image is {rgb.shape[1]}×{rgb.shape[0]}, says {colour.width}×{colour.height}",
            )
            return None
        if (depth.height, depth.width) != rgb.shape[:2]:
            self.reject(
                key,
                "invalid",
                f"depth {depth.width}×{depth.height} is not registered to the colour image",
            )
            return None
        info = self.info.get(robot)
        depth_mm, intrinsics = None, None
        if info is not None and (info.width, info.height) == (colour.width, colour.height):
            depth_mm = np.frombuffer(depth.data, dtype="<u2").reshape(depth.height, depth.width)
            intrinsics = (info.fx, info.fy, info.cx, info.cy)
        elif info is not None:
            self.reject(
                keys.topic_key(robot, "camera/info"), "invalid", "intrinsics for another image size"
            )
        return Frame(
            robot,
            pair.stamp_ns,
            rgb,
            depth_mm,
            intrinsics,
            info.depth_scale if info else 0.001,
            (time.perf_counter() - started) * 1e3,
        )

    def _finish(self, frame: "Frame", boxes: np.ndarray) -> None:
        started = time.perf_counter()
        robot = frame.robot
        # Without matching intrinsics there are no 3D fingertips, hence never a grasp.
        points, verdict = frame_points(
            boxes,
            frame.depth_mm,
            frame.intrinsics,
            self.grasp[robot],
            frame.depth_scale,
            self.held[robot],
        )
        self.fingertip_pubs[robot].publish(
            stamp_ns=frame.stamp_ns,
            frame_stamp_ns=frame.stamp_ns,
            boxes=[[float(v) for v in row[:5]] + [int(row[5])] for row in boxes],
            points=points.tolist(),
            grasped=bool(verdict),
            model=self.detector.name,
        )
        self.last_published[robot] = frame.stamp_ns
        if self.debug_image:
            height, width = frame.rgb.shape[:2]
            self.debug_pubs[robot].publish(
                stamp_ns=frame.stamp_ns,
                format="jpeg",
                width=width,
                height=height,
                data=draw_detections(frame.rgb, boxes, verdict),
            )
        self.frames += 1
        self.grasped_frames += int(verdict)
        finish_ms = (time.perf_counter() - started) * 1e3
        self.process_ms.add(frame.prepare_ms + frame.detect_ms + finish_ms)

    def teardown(self) -> None:
        close = getattr(self.detector, "close", None)  # MediaPipe's graph holds threads
        if close is not None:
            close()

    def status_extra(self) -> dict[str, Any]:
        unpaired = sum(m.unpaired for m in self.matchers.values())
        return {
            "model": self.detector.name,
            "frames": self.frames,
            "grasped_frames": self.grasped_frames,
            "dropped_stale": self.dropped,
            "unpaired": unpaired,
            "grasp": dict(self.grasp),
            "object": dict(self.held),
            "camera_info": {r: r in self.info for r in self.robots},
            "process_ms_p50": self.process_ms.percentile(0.5),
            "process_ms_p99": self.process_ms.percentile(0.99),
            "frames_per_batch": (
                round(self.batched_frames / self.batches, 2) if self.batches else None
            ),
        }
