"""The two fingertip detectors side by side, and how much the renders look like hands.

- judge: MediaPipe's hand landmarker, which learnt from photographs of real hands, as the
  judge of the simulated hand. Frames of the study subjects' receiving acts (push, hold,
  pull, pull-up), one random look per trial, in the approach (0.2 s before the onset) and
  with the hand closed on the object (0.1 and 0.3 s after): the share of frames where it
  finds a hand, with its Wilson 95 % interval, per hand model (``capsules``, what the SSD
  learnt, and the human-shaped ``mesh`` of ``sim/hand.py``). Issue 17's target: ≥ 90 %.
- compare: the SSD (``--detector ssd``) and MediaPipe (``--detector mediapipe``) on the
  same held-out frames of the capsule hand: VOC AP@0.5 of the fingertips against the
  annotator's boxes (subject d10, whom the SSD never saw), the grasp verdict per trial
  (majority of its frames, as ``bench_fingertips --part grasp``) over study subjects,
  false grasps on no-action and bump, boxes on frames with no hand, and the time per frame
  on one core (the process pinned to core 0).

- variations: what each variation of issue 17 costs the committed SSD, which learnt the
  bottle, the capsule hand at its one shape and bare skin: the trial verdicts (as in
  compare) on each other object, with every hand shaped at random (size, fingers, grasp
  style, thumb), with every hand gloved, and with the human-shaped mesh hand, beside the
  baseline; the bumps show LAB.md's 0–2 fingertips in all of them.

Run: .venv/bin/python -m bench.bench_detectors [--part judge|compare|variations]
[--subjects N]
"""

import argparse
import collections
import os
import time
from pathlib import Path

import cv2
import numpy as np

from bench._harness import percentile, result
from services.fingertip_detector.detector import (
    DEFAULT_MODEL,
    Detector,
    frame_points,
    load_detector,
)
from services.fingertip_detector.evaluate import GroundTruth, mean_average_precision
from services.fingertip_detector.grasp_rule import FINGER, THUMB
from tools.action_trials import wilson

RECEIVING = ("push", "hold", "pull", "pull-up")
GRASP_ACTIONS = ("push", "hold", "pull", "pull-up")  # the hand is around the object
JUDGE_OFFSETS_S = {"approach": -0.2, "closing": 0.1, "closed": 0.3}


def _scored(by_action: dict[str, list[bool]]) -> dict[str, float | int]:
    """Trial verdicts right, their rate with its Wilson 95 % interval, and false grasps."""
    trials = sum(len(v) for v in by_action.values())
    correct = sum(sum(v) for v in by_action.values())
    low, high = wilson(correct, trials)
    keep = [v for a in ("no-action", "bump") for v in by_action.get(a, [])]
    return {
        "trials": trials,
        "correct": correct,
        "verdict": round(correct / trials, 4),
        "wilson_low": round(low, 4),
        "wilson_high": round(high, 4),
        "false_grasps": len(keep) - sum(keep),
    }


def _jpeg_round_trip(rgb: np.ndarray) -> np.ndarray:
    jpeg = cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])[1]
    return cv2.imdecode(jpeg, cv2.IMREAD_COLOR)[:, :, ::-1].copy()


def judge(subject_ids: list[str]) -> None:
    from services.fingertip_detector.landmarker import LandmarkDetector
    from sim.frames import FrameSource
    from sim.looks import random_appearance
    from sim.receiver import plan_trial, subject

    landmarker = LandmarkDetector(score_threshold=0.0)
    for hand_model in ("capsules", "mesh"):
        source = FrameSource(hand_model=hand_model)
        rng = np.random.default_rng(11)  # the same looks for both hands
        found: dict[str, list[bool]] = collections.defaultdict(list)
        for subject_id in subject_ids:
            for action in RECEIVING:
                trial = plan_trial(subject(subject_id), action, 0)
                look = random_appearance(rng, occluder_share=0.0)
                times = [trial.onset_s + offset for offset in JUDGE_OFFSETS_S.values()]
                frames = source.trial_frames(trial, times, "power", look=look)
                for phase, frame in zip(JUDGE_OFFSETS_S, frames, strict=True):
                    hands = landmarker(_jpeg_round_trip(frame.colour))
                    found[phase].append(len(hands) > 0)
        source.close()
        everything = [v for values in found.values() for v in values]
        for phase, values in [*found.items(), ("all", everything)]:
            low, high = wilson(sum(values), len(values))
            print(
                f"{hand_model:8s} {phase:8s}: hand found in {sum(values)}/{len(values)} "
                f"[{low:.3f}, {high:.3f}]"
            )
            result(
                part="judge",
                hand_model=hand_model,
                phase=phase,
                frames=len(values),
                found=sum(values),
                share=round(sum(values) / len(values), 4),
                wilson_low=round(low, 4),
                wilson_high=round(high, 4),
            )
    landmarker.close()


def _truth(frame: object) -> GroundTruth:
    tips = frame.fingertips  # type: ignore[attr-defined]
    boxes = np.array([tip.box for tip in tips], dtype=float).reshape(-1, 4)
    classes = np.array([THUMB if tip.name == "thumb" else FINGER for tip in tips], dtype=int)
    return GroundTruth(boxes, classes, np.zeros(len(tips), dtype=bool))


def compare(subject_ids: list[str]) -> None:
    import torch

    from sim.frames import FrameSource, frame_times
    from sim.looks import random_appearance
    from sim.receiver import ACTIONS, plan_trial, subject

    os.sched_setaffinity(0, {0})  # one core, for both
    torch.set_num_threads(1)
    detectors: dict[str, Detector] = {
        "ssd": load_detector("ssd"),
        "mediapipe": load_detector("mediapipe"),
    }
    low_threshold = {"ssd": 0.01, "mediapipe": 0.0}  # AP ranks every detection
    source = FrameSource()
    intrinsics = source.lab.intrinsics()
    camera = (intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy)
    # Held-out annotated frames: d10, every action, frames as the dataset draws them.
    rng = np.random.default_rng(5)
    held_out = []
    for index in range(8):
        for action in ACTIONS:
            trial = plan_trial(subject("d10"), action, 100 + index)
            for frame in source.trial_frames(trial, frame_times(trial, 4, rng), rng=rng):
                held_out.append((_jpeg_round_trip(frame.colour), _truth(frame)))
    for name, detector in detectors.items():
        found = [detector.batch([rgb], low_threshold[name])[0] for rgb, _ in held_out]
        truths = [truth for _, truth in held_out]
        map50, per_class = mean_average_precision(found, truths, 0.5)
        finger_ap, thumb_ap = per_class
        print(
            f"{name}: AP@0.5 finger {finger_ap:.3f}, thumb {thumb_ap:.3f} ({len(held_out)} frames)"
        )
        result(
            part="compare_ap",
            detector=name,
            frames=len(held_out),
            map50=round(map50, 4),
            ap50_finger=round(per_class[0], 4),
            ap50_thumb=round(per_class[1], 4),
        )
    # Trial verdicts on study subjects, and boxes on frames with no one there.
    verdicts: dict[str, dict[str, list[bool]]] = {
        n: collections.defaultdict(list) for n in detectors
    }
    empty_boxes = dict.fromkeys(detectors, 0)
    empty_frames = 0
    timings: dict[str, list[float]] = {n: [] for n in detectors}
    look_rng = np.random.default_rng(9)
    for subject_id in subject_ids:
        for action in ACTIONS:
            trial = plan_trial(subject(subject_id), action, 0)
            look = random_appearance(look_rng, occluder_share=0.0)
            times = list(trial.onset_s + np.arange(0.0, 0.5, 1 / 15))
            frames = [
                (_jpeg_round_trip(f.colour), f.depth)
                for f in source.trial_frames(trial, times, "power", look=look)
            ]
            if action == "no-action":
                empty_frames += len(frames)
            for name, detector in detectors.items():
                seen = []
                for rgb, depth in frames:
                    started = time.perf_counter()
                    boxes = detector(rgb)
                    _, verdict = frame_points(boxes, depth, camera, "power")
                    timings[name].append((time.perf_counter() - started) * 1e3)
                    seen.append(verdict)
                    if action == "no-action":
                        empty_boxes[name] += len(boxes)
                trial_verdict = sum(seen) * 2 > len(seen)
                verdicts[name][action].append(trial_verdict == (action in GRASP_ACTIONS))
    source.close()
    for name in detectors:
        by_action = verdicts[name]
        score = _scored(by_action)
        p50 = percentile(timings[name], 50)
        print(
            f"{name}: verdicts {score['correct']}/{score['trials']} "
            f"[{score['wilson_low']:.3f}, {score['wilson_high']:.3f}] ("
            + ", ".join(f"{a} {sum(v)}/{len(v)}" for a, v in by_action.items())
            + f"), false grasps {score['false_grasps']}, boxes on {empty_frames} empty frames "
            f"{empty_boxes[name]}, {p50:.1f} ms per frame on one core"
        )
        result(
            part="compare_trials",
            detector=name,
            **score,
            empty_frames=empty_frames,
            boxes_on_empty_frames=empty_boxes[name],
            frame_ms_p50=round(p50, 2),
            frame_ms_p99=round(percentile(timings[name], 99), 2),
            fps_one_core=round(1e3 / p50, 1),
        )


VARIATIONS = (
    ("baseline", {}),
    ("can", {"held": "can"}),
    ("mug", {"held": "mug"}),
    ("box", {"held": "box"}),
    ("book", {"held": "book"}),
    ("hands varied", {"vary_hands": True}),
    ("gloves", {"glove_share": 1.0}),
    ("mesh hand", {"hand_model": "mesh"}),
)


def variations(subject_ids: list[str], model: Path = DEFAULT_MODEL) -> None:
    import torch

    from sim.frames import FrameSource
    from sim.hand_shape import random_hand_shape
    from sim.looks import random_appearance
    from sim.receiver import ACTIONS, plan_trial, subject

    os.sched_setaffinity(0, {0})
    torch.set_num_threads(1)
    detector = load_detector("ssd", model)
    print(f"model {model}")
    for name, options in VARIATIONS:
        held = str(options.get("held", "bottle"))
        source = FrameSource(held=held, hand_model=str(options.get("hand_model", "capsules")))
        camera = source.lab.intrinsics()
        intrinsics = (camera.fx, camera.fy, camera.cx, camera.cy)
        rng = np.random.default_rng(21)  # the same looks and shapes for every variation
        verdicts: dict[str, list[bool]] = collections.defaultdict(list)
        for subject_id in subject_ids:
            for action in ACTIONS:
                trial = plan_trial(subject(subject_id), action, 0)
                look = random_appearance(
                    rng, occluder_share=0.0, glove_share=float(options.get("glove_share", 0.0))
                )
                shape = random_hand_shape(rng) if options.get("vary_hands") else None
                grasp = source.lab.held.grasps[0]
                times = list(trial.onset_s + np.arange(0.0, 0.5, 1 / 15))
                seen = []
                for frame in source.trial_frames(trial, times, grasp, look=look, hand_shape=shape):
                    boxes = detector(_jpeg_round_trip(frame.colour))
                    seen.append(frame_points(boxes, frame.depth, intrinsics, grasp, held=held)[1])
                verdicts[action].append((sum(seen) * 2 > len(seen)) == (action in GRASP_ACTIONS))
        source.close()
        score = _scored(verdicts)
        print(
            f"{name:13s}: {score['correct']}/{score['trials']} "
            f"[{score['wilson_low']:.3f}, {score['wilson_high']:.3f}] ("
            + ", ".join(f"{a} {sum(v)}/{len(v)}" for a, v in verdicts.items())
            + f"), false grasps {score['false_grasps']}"
        )
        result(part="variations", variation=name.replace(" ", "_"), **score)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--part", choices=("judge", "compare", "variations", "all"), default="all")
    parser.add_argument("--subjects", type=int, default=12, help="study subjects s01…")
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL, help="the SSD's weights")
    args = parser.parse_args()
    subject_ids = [f"s{n:02d}" for n in range(1, args.subjects + 1)]
    if args.part in ("judge", "all"):
        judge(subject_ids)
    if args.part in ("compare", "all"):
        compare(subject_ids)
    if args.part in ("variations", "all"):
        variations(subject_ids, args.model)


if __name__ == "__main__":
    main()
