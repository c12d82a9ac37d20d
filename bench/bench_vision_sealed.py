"""Issue 17's test of the fingertip detector: every variation on, subjects it never saw.

Two populations of the same protocol, on subject ids no data set, study or tuning had used
before 2026-12-17: ``dev`` (u01–u30) for development, ``sealed`` (v01–v30) measured once,
on a committed tree, the report written to ``docs/study/vision-sealed-<commit>/``.

- **Frames** (subjects 01–10): ``handover dataset fingertips`` with every object of the
  catalogue drawn per trial (the book, which no model was trained on, among them), every
  hand shaped at random (size, finger length and thickness, two to five digits on the
  object, where the thumb sits), 20 % gloved, every frame its own random look; 6 acts × 4
  trials × 4 frames per subject. VOC AP of the fingertips at IoU 0.5 and 0.7, per class and
  per object.
- **Trials** (subjects 11–30): each act once per object (the object's grasp drawn from
  those it takes), one random look and hand shape per trial (gloved 20 %), frames at 15 Hz
  over the half second after the onset; the trial's verdict is the majority of its frames
  (as ``bench_fingertips --part grasp``): right when it says grasped on push, hold, pull and
  pull-up (the hand is round the object) and not grasped on no-action and bump. The rate
  per object with its Wilson 95 % interval, false grasps on no-action and bump, and the
  rate without the thumb-and-index grasps, which LAB.md §6's rule (three digits) cannot see.
- **Speed**: the detector's time per frame on one core (``--core``, one torch thread).

Targets (issue 17): mAP@0.5 ≥ 0.97 and mAP@0.7 ≥ 0.85; verdict ≥ 99 % on every object;
no false grasp; ≥ 30 fps on one core.

Run: .venv/bin/python -m bench.bench_vision_sealed --population dev|sealed [--model PATH]
[--frame-subjects N] [--trial-subjects N] [--objects a,b]
"""

import argparse
import collections
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench._harness import ROOT, percentile, result, sealed_commit
from bench.bench_detectors import GRASP_ACTIONS, _jpeg_round_trip, _scored
from common.objects import CATALOGUE
from services.fingertip_detector.detector import DEFAULT_MODEL, frame_points, load_detector

PREFIX = {"dev": "u", "sealed": "v"}
FRAME_SUBJECTS, TRIAL_SUBJECTS = 10, 20
TRIALS_PER_ACT, FRAMES_PER_TRIAL = 4, 4
SEED = 17


def _ids(population: str, first: int, count: int) -> list[str]:
    return [f"{PREFIX[population]}{n:02d}" for n in range(first, first + count)]


def frames_part(population: str, subjects: int, objects: list[str], model: Path, out: Path) -> dict:
    from services.fingertip_detector import model as ssd_model
    from services.fingertip_detector.data import load_split
    from services.fingertip_detector.evaluate import mean_average_precision
    from services.fingertip_detector.train import predict

    names = ",".join(_ids(population, 1, subjects))
    folder = out / "frames"
    command = [sys.executable, "-m", "tools.cli", "dataset", "fingertips", "--out", str(folder)]
    command += ["--subjects", names, "--test-subjects", names, "--val-subjects", ""]
    command += ["--objects", ",".join(objects), "--vary-hands", "--seed", str(SEED)]
    command += ["--trials", str(TRIALS_PER_ACT), "--frames-per-trial", str(FRAMES_PER_TRIAL)]
    subprocess.run(command, cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
    network, _ = ssd_model.load(model)
    samples = load_split(folder, "test")
    detections = predict(network, samples)
    records = map(json.loads, (folder / "frames.jsonl").read_text().splitlines())
    held = {record["name"]: record["object"] for record in records}
    figures: dict[str, Any] = {
        "images": len(samples),
        "boxes": int(sum(len(s.boxes) for s in samples)),
    }
    for group in ["all", *objects]:
        chosen = [i for i, s in enumerate(samples) if group == "all" or held[s.name] == group]
        truths = [samples[i].truth() for i in chosen]
        found = [detections[i] for i in chosen]
        row: dict[str, Any] = {"images": len(chosen)}
        for threshold in (0.5, 0.7):
            mean, (finger, thumb) = mean_average_precision(found, truths, threshold)
            row[f"map{round(threshold * 100)}"] = round(mean, 4)
            row[f"ap{round(threshold * 100)}_finger"] = round(finger, 4)
            row[f"ap{round(threshold * 100)}_thumb"] = round(thumb, 4)
        figures[group] = row
        result(part="frames", population=population, object=group, **row)
    return figures


def trials_part(
    population: str, subjects: int, objects: list[str], model: Path, core: int = 0
) -> dict:
    import torch

    from sim.frames import FrameSource
    from sim.hand_shape import random_hand_shape
    from sim.looks import GLOVE_SHARE, random_appearance
    from sim.receiver import ACTIONS, plan_trial, subject

    os.sched_setaffinity(0, {core})
    torch.set_num_threads(1)
    detector = load_detector("ssd", model)
    timings: list[float] = []
    figures: dict[str, Any] = {}
    for held in objects:
        source = FrameSource(held=held)
        camera = source.lab.intrinsics()
        intrinsics = (camera.fx, camera.fy, camera.cx, camera.cy)
        # Seeded by the population too: the sealed run at 4a44bba drew, per object, the same
        # looks and hands as the development run (docs/fingertip_detector.md).
        rng = np.random.default_rng([SEED, list(CATALOGUE).index(held), ord(PREFIX[population])])
        verdicts: dict[str, list[bool]] = collections.defaultdict(list)
        without: dict[str, list[bool]] = collections.defaultdict(list)  # no two-digit grasps
        for subject_id in _ids(population, FRAME_SUBJECTS + 1, subjects):
            for action in ACTIONS:
                trial = plan_trial(subject(subject_id), action, 0)
                look = random_appearance(rng, occluder_share=0.0, glove_share=GLOVE_SHARE)
                shape = random_hand_shape(rng)
                grasp = str(rng.choice(source.lab.held.grasps))
                times = list(trial.onset_s + np.arange(0.0, 0.5, 1 / 15))
                seen = []
                for frame in source.trial_frames(trial, times, grasp, look=look, hand_shape=shape):
                    rgb = _jpeg_round_trip(frame.colour)
                    started = time.perf_counter()
                    boxes = detector(rgb)
                    seen.append(frame_points(boxes, frame.depth, intrinsics, grasp, held=held)[1])
                    timings.append((time.perf_counter() - started) * 1e3)
                right = (sum(seen) * 2 > len(seen)) == (action in GRASP_ACTIONS)
                verdicts[action].append(right)
                if not (action in GRASP_ACTIONS and shape.digits < 3):
                    without[action].append(right)
        source.close()
        score, score_without = _scored(verdicts), _scored(without)
        excluded = score["trials"] - score_without["trials"]
        wrong_two_digit = excluded - (score["correct"] - score_without["correct"])
        figures[held] = {
            **score,
            "by_action": {a: f"{sum(v)}/{len(v)}" for a, v in verdicts.items()},
            "two_digit_trials": excluded,
            "two_digit_wrong": wrong_two_digit,
            "without_two_digit": score_without,
        }
        print(
            f"{held:7s}: {score['correct']}/{score['trials']} "
            f"[{score['wilson_low']:.3f}, {score['wilson_high']:.3f}] ("
            + ", ".join(f"{a} {sum(v)}/{len(v)}" for a, v in verdicts.items())
            + f"), false grasps {score['false_grasps']}; {excluded} two-digit grasps "
            f"({wrong_two_digit} missed); without them {score_without['correct']}/"
            f"{score_without['trials']} [{score_without['wilson_low']:.3f}, "
            f"{score_without['wilson_high']:.3f}]"
        )
        result(part="trials", population=population, object=held, **score)
    p50 = percentile(timings, 50)
    figures["speed"] = {
        "frames": len(timings),
        "ms_p50": round(p50, 2),
        "ms_p99": round(percentile(timings, 99), 2),
        "fps_one_core": round(1e3 / p50, 1),
    }
    result(part="speed", population=population, **figures["speed"])
    return figures


def write_report(out: Path, header: str, frames: dict, trials: dict) -> None:
    lines = [f"# Fingertip detector, issue 17's test\n\n{header}\n"]
    lines.append("## Frames: VOC AP\n\n| object | images | mAP@0.5 | finger | thumb | mAP@0.7 |")
    lines.append("|---|---|---|---|---|---|")
    for group, row in frames.items():
        if isinstance(row, dict):
            lines.append(
                f"| {group} | {row['images']} | {row['map50']} | {row['ap50_finger']} | "
                f"{row['ap50_thumb']} | {row['map70']} |"
            )
    lines.append(
        "\n## Trials: grasp verdicts\n\n| object | right | Wilson 95 % | per act | false grasps "
        "| two-digit grasps (missed) | right without them |\n|---|---|---|---|---|---|---|"
    )
    for held, row in trials.items():
        if held == "speed":
            continue
        w = row["without_two_digit"]
        acts = ", ".join(f"{a} {v}" for a, v in row["by_action"].items())
        lines.append(
            f"| {held} | {row['correct']}/{row['trials']} | [{row['wilson_low']}, "
            f"{row['wilson_high']}] | {acts} | {row['false_grasps']} | "
            f"{row['two_digit_trials']} ({row['two_digit_wrong']}) | {w['correct']}/{w['trials']} "
            f"[{w['wilson_low']}, {w['wilson_high']}] |"
        )
    speed = trials["speed"]
    lines.append(
        f"\n## Speed, one core\n\n{speed['frames']} frames: p50 {speed['ms_p50']} ms, "
        f"p99 {speed['ms_p99']} ms, {speed['fps_one_core']} fps.\n"
    )
    (out / "REPORT.md").write_text("\n".join(lines))
    (out / "summary.json").write_text(json.dumps({"frames": frames, "trials": trials}, indent=1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--population", choices=tuple(PREFIX), required=True)
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    parser.add_argument("--frame-subjects", type=int, default=FRAME_SUBJECTS)
    parser.add_argument("--trial-subjects", type=int, default=TRIAL_SUBJECTS)
    parser.add_argument("--objects", default=",".join(CATALOGUE))
    parser.add_argument("--out", type=Path, help="dev: where the frames and report go")
    parser.add_argument("--core", type=int, default=0, help="the one core the trials run on")
    args = parser.parse_args()
    objects = [name.strip() for name in args.objects.split(",") if name.strip()]
    unknown = set(objects) - set(CATALOGUE)
    if unknown:
        parser.error(f"unknown objects {sorted(unknown)}")
    if not 1 <= args.frame_subjects <= FRAME_SUBJECTS or not 1 <= args.trial_subjects <= 20:
        parser.error("--frame-subjects is 1 … 10, --trial-subjects 1 … 20")
    if args.population == "sealed":
        full = (args.frame_subjects, args.trial_subjects) == (FRAME_SUBJECTS, TRIAL_SUBJECTS)
        if not full or objects != list(CATALOGUE):
            parser.error("the sealed population runs whole: every subject and object")
        commit, report = sealed_commit("vision")
        work = ROOT / "build" / f"vision-sealed-{commit[:7]}"
        header = f"Sealed, run once at {commit[:7]} with `{args.model}`."
    else:
        report = work = args.out or ROOT / "build" / "vision-dev"
        header = f"Development population (u-subjects), `{args.model}`."
    work.mkdir(parents=True, exist_ok=True)
    report.mkdir(parents=True, exist_ok=True)
    began = time.monotonic()
    frames = frames_part(args.population, args.frame_subjects, objects, args.model, work)
    trials = trials_part(args.population, args.trial_subjects, objects, args.model, args.core)
    header += f" {(time.monotonic() - began) / 60:.1f} min on this machine."
    write_report(report, header, frames, trials)
    print(f"report: {report / 'REPORT.md'}")


if __name__ == "__main__":
    main()
