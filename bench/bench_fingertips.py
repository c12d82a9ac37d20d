"""fingertip_detector: accuracy on held-out subjects, the grasp verdict per trial, speed.

- accuracy: VOC mAP@0.5 and mAP@0.7 of the model on a VOC folder's ``test`` split (by
  default the held-out subjects d09 and d10 of ``handover dataset fingertips``, written
  to a temporary folder). Targets: ≥ 0.96 and ≥ 0.80.
- grasp: the study subjects s01–s30 (never seen in training), each action once, in both
  grasps (360 trials). Frames at 30 fps over the half second after contact, each look
  random; the trial's verdict is the majority of its frames' verdicts, expected True for
  push, hold, pull and pull-up (hand around the object, LAB.md §5) and False for no-action
  and bump. Also the same rule on the annotated (true) fingertips. Target ≥ 98 %.
  ``--score-thresholds 0.3,0.5`` reports each threshold from one detection pass.
- calibrate: the same on the dataset's training subjects d01–d08, on trials the dataset
  never rendered: where the service's score threshold is chosen, so that the study
  subjects only ever measure it.
- speed: one core, JPEG 424×240 decode + detection + depth back-projection + rule per
  frame, in process; then the service itself pinned to one core (taskset), fed as fast as
  it takes frames over Zenoh, its fingertips counted. Target ≥ 30 frames/s.

- batch: detection throughput by batch size on one core, then the service on one core fed
  by several cameras at 30 fps each (it runs one forward pass over every camera's newest
  frame): frames processed per second and frames per batch.

Run: .venv/bin/python -m bench.bench_fingertips [--part accuracy|grasp|calibrate|speed|batch]
"""

import argparse
import collections
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
import torch
import zenoh

from bench._harness import ROOT, percentile, result, router
from services.fingertip_detector.detector import (
    DEFAULT_MODEL,
    SCORE_THRESHOLD,
    FingertipDetector,
    analyse_frame,
)
from services.fingertip_detector.grasp_rule import fingertip_points, grasped, object_planes

if TYPE_CHECKING:
    from sim.frames import Frame

GRASP_ACTIONS = ("push", "hold", "pull", "pull-up")


def accuracy(model: Path, data: Path | None) -> None:
    from services.fingertip_detector import model as ssd_model
    from services.fingertip_detector.data import load_split
    from services.fingertip_detector.train import evaluate

    temporary = None
    if data is None:
        temporary = Path(tempfile.mkdtemp(prefix="fingertips-"))
        data = temporary
        subprocess.run(
            [
                sys.executable,
                "-m",
                "tools.cli",
                "dataset",
                "fingertips",
                "--out",
                str(data),
                "--subjects",
                "d09,d10",
                "--test-subjects",
                "d09,d10",
                "--trials",
                "12",
            ],
            cwd=ROOT,
            check=True,
        )
    network, _ = ssd_model.load(model)
    samples = load_split(data, "test")
    metrics = evaluate(network, samples)
    metrics.pop("curves")
    print(json.dumps(metrics))
    result(
        part="accuracy",
        images=metrics["images"],
        boxes=metrics["boxes"],
        map50=metrics["mAP@0.5"],
        map70=metrics["mAP@0.7"],
    )
    if temporary is not None:
        shutil.rmtree(temporary)


def grasp(
    model: Path,
    subject_ids: list[str],
    window_s: float,
    thresholds: list[float],
    trial_index: int = 0,
    part: str = "grasp",
) -> None:
    """Trial verdicts at each score threshold (one detection pass, filtered per threshold)."""
    from sim.frames import FrameSource
    from sim.looks import random_appearance
    from sim.receiver import ACTIONS, plan_trial, subject

    detector = FingertipDetector.load(model, score_threshold=min(thresholds))
    source = FrameSource()
    intrinsics = source.lab.intrinsics()
    camera = (intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy)
    rng = np.random.default_rng(7)
    outcomes = {t: collections.defaultdict(list) for t in thresholds}
    frame_hits = dict.fromkeys(thresholds, 0)
    oracle: list[bool] = []
    frame_count = 0
    started = time.perf_counter()
    for subject_id in subject_ids:
        for action in ACTIONS:
            trial = plan_trial(subject(subject_id), action, trial_index)
            times = list(trial.onset_s + np.arange(0.0, window_s, 1 / 30))
            expected = action in GRASP_ACTIONS
            for hand_grasp in ("power", "pinch"):
                look = random_appearance(rng, occluder_share=0.0)
                verdicts: dict[float, list[bool]] = {t: [] for t in thresholds}
                true_verdicts = []
                for frame in source.trial_frames(trial, times, hand_grasp, look=look):
                    jpeg = cv2.imencode(
                        ".jpg", frame.colour[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90]
                    )[1]
                    rgb = cv2.imdecode(jpeg, cv2.IMREAD_COLOR)[:, :, ::-1]
                    boxes = detector(rgb)
                    for threshold in thresholds:
                        kept = boxes[boxes[:, 4] >= threshold]
                        points = fingertip_points(kept, frame.depth, *camera)
                        verdict = grasped(points, kept[:, 5].astype(int), object_planes(hand_grasp))
                        verdicts[threshold].append(verdict)
                    true_verdicts.append(_true_verdict(frame, camera, hand_grasp))
                    frame_count += 1
                for threshold, seen in verdicts.items():
                    trial_verdict = sum(seen) * 2 > len(seen)
                    outcomes[threshold][action].append(trial_verdict == expected)
                    frame_hits[threshold] += sum(v == expected for v in seen)
                oracle.append((sum(true_verdicts) * 2 > len(true_verdicts)) == expected)
    source.close()
    print(f"{len(subject_ids)} subjects, {time.perf_counter() - started:.0f} s")
    for threshold in thresholds:
        by_action = outcomes[threshold]
        trials = sum(len(v) for v in by_action.values())
        correct = sum(sum(v) for v in by_action.values())
        print(
            f"score ≥ {threshold}: "
            + ", ".join(f"{a} {sum(v)}/{len(v)}" for a, v in by_action.items())
        )
        result(
            part=part,
            score_threshold=threshold,
            trials=trials,
            correct=correct,
            verdict=round(correct / trials, 4),
            oracle_verdict=round(sum(oracle) / len(oracle), 4),
            frame_accuracy=round(frame_hits[threshold] / frame_count, 4),
        )


def _true_verdict(frame: "Frame", camera: tuple[float, ...], hand_grasp: str) -> bool:
    from services.fingertip_detector.grasp_rule import (
        FINGER,
        THUMB,
        fingertip_points,
        grasped,
        object_planes,
    )

    boxes = np.array(
        [[*tip.box, 1.0, THUMB if tip.name == "thumb" else FINGER] for tip in frame.fingertips]
    ).reshape(-1, 6)
    points = fingertip_points(boxes, frame.depth, *camera)
    return grasped(points, boxes[:, 5].astype(int), object_planes(hand_grasp))


def _held_out_frames(count: int) -> list[tuple[bytes, np.ndarray]]:
    from sim.frames import FrameSource, frame_times
    from sim.receiver import plan_trial, subject

    source = FrameSource()
    rng = np.random.default_rng(3)
    frames = []
    for index in range(count // 4):
        trial = plan_trial(subject("d10"), ("hold", "pull", "push", "no-action")[index % 4], index)
        for frame in source.trial_frames(trial, frame_times(trial, 4, rng), rng=rng):
            jpeg = cv2.imencode(".jpg", frame.colour[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])[1]
            frames.append((jpeg.tobytes(), frame.depth))
    source.close()
    return frames


def speed(model: Path, seconds: float) -> None:
    from common import keys, schemas
    from common.session import ZenohSettings, open_session

    frames = _held_out_frames(40)
    torch.set_num_threads(1)
    detector = FingertipDetector.load(model)
    camera = (216.5, 216.5, 211.5, 119.5)
    timings = []
    for round_ in range(3):
        for jpeg, depth in frames:
            started = time.perf_counter()
            rgb = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
            analyse_frame(detector, rgb, depth, camera, "power")
            if round_:
                timings.append((time.perf_counter() - started) * 1e3)
    p50, p99 = percentile(timings, 50), percentile(timings, 99)
    print(f"in process, one core: p50 {p50:.1f} ms, p99 {p99:.1f} ms per frame")
    with router() as endpoint:
        log = open(Path(tempfile.gettempdir()) / "bench-fingertips-service.log", "wb")  # noqa: SIM115
        service = subprocess.Popen(
            [
                "taskset",
                "-c",
                "0",
                sys.executable,
                "-m",
                "tools.cli",
                "fingertip_detector",
                "--connect",
                endpoint,
                "--model",
                str(model),
            ],
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        session = open_session(ZenohSettings(connect=[endpoint], connect_timeout_s=10))
        got: list[int] = []
        lock = threading.Lock()

        def on_fingertips(sample: zenoh.Sample) -> None:
            with lock:
                got.append(time.monotonic_ns())

        subscriber = session.declare_subscriber(keys.topic_key("gen3", "fingertips"), on_fingertips)
        while not list(
            session.liveliness().get("handover/gen3/alive/fingertip_detector", timeout=1)
        ):
            if service.poll() is not None:
                raise RuntimeError("the service did not start")
        block = {"congestion_control": zenoh.CongestionControl.BLOCK}
        publishers = {
            t: session.declare_publisher(keys.topic_key("gen3", t), **block)
            for t in ("camera/info", "camera/color", "camera/depth")
        }
        head = {"robot": "gen3", "seq": 0}
        publishers["camera/info"].put(
            schemas.encode(
                schemas.CameraInfo(
                    **head,
                    stamp_ns=time.time_ns(),
                    width=424,
                    height=240,
                    fx=216.5,
                    fy=216.5,
                    cx=211.5,
                    cy=119.5,
                    depth_scale=0.001,
                    frame="camera_color_optical",
                )
            )
        )
        # Offered at 60 fps, twice what the camera gives: the service takes what it can.
        deadline = time.monotonic() + seconds
        sent = 0
        while time.monotonic() < deadline:
            jpeg, depth = frames[sent % len(frames)]
            stamp = time.time_ns()
            head = {"robot": "gen3", "seq": sent, "stamp_ns": stamp}
            publishers["camera/color"].put(
                schemas.encode(
                    schemas.CompressedImage(**head, format="jpeg", width=424, height=240, data=jpeg)
                )
            )
            publishers["camera/depth"].put(
                schemas.encode(
                    schemas.DepthImage(
                        **head,
                        width=424,
                        height=240,
                        encoding="16UC1",
                        data=depth.astype("<u2").tobytes(),
                    )
                )
            )
            sent += 1
            time.sleep(max(0.0, 1 / 60 - 0.001))
        time.sleep(0.5)
        with lock:
            stamps = [t for t in got if t >= got[0] + 1_000_000_000] if got else []
        rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e9) if len(stamps) > 1 else 0.0
        subscriber.undeclare()
        session.close()
        service.terminate()
        service.wait(10)
        log.close()
    print(f"service on one core: {len(got)} of {sent} offered frames processed, {rate:.1f} fps")
    result(
        part="speed",
        frame_ms_p50=round(p50, 2),
        frame_ms_p99=round(p99, 2),
        in_process_fps=round(1e3 / p50, 1),
        service_fps=round(rate, 1),
        offered=sent,
    )


def batching(model: Path, seconds: float, robot_counts: list[int]) -> None:
    """Frames per second with batching: in process by batch size, then the service."""
    from common import keys, schemas
    from common.session import ZenohSettings, open_session

    frames = _held_out_frames(16)
    torch.set_num_threads(1)
    detector = FingertipDetector.load(model)
    rgbs = [
        cv2.imdecode(np.frombuffer(j, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1] for j, _ in frames
    ]
    for size in (1, 2, 4, 8):
        times = []
        for repeat in range(12):
            batch = [rgbs[(repeat * size + i) % len(rgbs)] for i in range(size)]
            started = time.perf_counter()
            detector.batch(batch)
            times.append(time.perf_counter() - started)
        fps = size / percentile(times[2:], 50)
        print(f"in process, one core, batches of {size}: {fps:.1f} frames/s")
        result(part="batch_in_process", batch=size, frames_per_s=round(fps, 1))
    for robots in robot_counts:
        names = [f"cam{i:02d}" for i in range(robots)]
        with router() as endpoint:
            log = open(Path(tempfile.gettempdir()) / "bench-fingertips-batch.log", "wb")  # noqa: SIM115
            argv = [sys.executable, "-m", "tools.cli", "fingertip_detector"]
            argv += ["--connect", endpoint, "--robot", ",".join(names), "--model", str(model)]
            service = subprocess.Popen(
                ["taskset", "-c", "0", *argv], cwd=ROOT, stdout=log, stderr=subprocess.STDOUT
            )
            session = open_session(ZenohSettings(connect=[endpoint], connect_timeout_s=10))
            got = collections.Counter()

            def on_fingertips(sample: zenoh.Sample, got: collections.Counter = got) -> None:
                got[str(sample.key_expr).split("/")[1]] += 1

            subscriber = session.declare_subscriber("handover/*/fingertips", on_fingertips)
            while not list(
                session.liveliness().get(
                    f"handover/{names[-1]}/alive/fingertip_detector", timeout=1
                )
            ):
                if service.poll() is not None:
                    raise RuntimeError("the service did not start")
            publishers = {
                (r, t): session.declare_publisher(keys.topic_key(r, t))
                for r in names
                for t in ("camera/info", "camera/color", "camera/depth")
            }
            for robot in names:
                info = schemas.CameraInfo(
                    robot=robot, seq=0, stamp_ns=time.time_ns(), width=424, height=240,
                    fx=216.5, fy=216.5, cx=211.5, cy=119.5, depth_scale=0.001,
                    frame="camera_color_optical",
                )  # fmt: skip
                publishers[(robot, "camera/info")].put(schemas.encode(info))
            started = time.monotonic()
            sent = 0
            while time.monotonic() - started < seconds:  # every camera at 30 fps
                due = started + sent / 30
                time.sleep(max(0.0, due - time.monotonic()))
                jpeg, depth = frames[sent % len(frames)]
                for robot in names:
                    head = {"robot": robot, "seq": sent, "stamp_ns": time.time_ns()}
                    colour = schemas.CompressedImage(
                        **head, format="jpeg", width=424, height=240, data=jpeg
                    )
                    depth_image = schemas.DepthImage(
                        **head, width=424, height=240, encoding="16UC1",
                        data=depth.astype("<u2").tobytes(),
                    )  # fmt: skip
                    publishers[(robot, "camera/color")].put(schemas.encode(colour))
                    publishers[(robot, "camera/depth")].put(schemas.encode(depth_image))
                sent += 1
            time.sleep(0.5)
            status = {}
            for reply in session.get(keys.status_key(names[0], "fingertip_detector"), timeout=3):
                if reply.ok is not None:
                    status = json.loads(reply.ok.payload.to_bytes())
            subscriber.undeclare()
            session.close()
            service.terminate()
            service.wait(10)
            log.close()
        processed = sum(got.values())
        offered = sent * robots
        print(
            f"service on one core, {robots} cameras at 30 fps: {processed} of {offered} frames "
            f"({processed / seconds:.1f} frames/s), {status.get('frames_per_batch')} a batch"
        )
        result(
            part="batch_service",
            cameras=robots,
            offered_fps=round(offered / seconds, 1),
            processed_fps=round(processed / seconds, 1),
            frames_per_batch=status.get("frames_per_batch"),
            processed_share=round(processed / offered, 3),
        )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument(
        "--part",
        choices=("accuracy", "grasp", "calibrate", "speed", "batch", "all"),
        default="all",
    )
    parser.add_argument("--cameras", default="1,2,4,6", help="batch: cameras fed to the service")
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    parser.add_argument("--data", type=Path, default=None, help="VOC folder with a test split")
    parser.add_argument("--subjects", type=int, default=30, help="study subjects for grasp")
    parser.add_argument("--window", type=float, default=0.5, help="seconds after contact")
    parser.add_argument("--seconds", type=float, default=15.0, help="service feed time")
    parser.add_argument(
        "--score-thresholds",
        type=lambda text: [float(v) for v in text.split(",")],
        default=[SCORE_THRESHOLD],
        help="comma separated; the grasp parts report each",
    )
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    if args.part in ("accuracy", "all"):
        accuracy(args.model, args.data)
    if args.part in ("grasp", "all"):
        study = [f"s{n:02d}" for n in range(1, args.subjects + 1)]
        grasp(args.model, study, args.window, args.score_thresholds)
    if args.part == "calibrate":
        # The dataset's training subjects, on trials the dataset never used.
        training = [f"d{n:02d}" for n in range(1, 9)]
        grasp(args.model, training, args.window, args.score_thresholds, 100, "calibrate")
    if args.part in ("speed", "all"):
        speed(args.model, args.seconds)
    if args.part in ("batch", "all"):
        batching(args.model, args.seconds, [int(n) for n in args.cameras.split(",")])


if __name__ == "__main__":
    main()
