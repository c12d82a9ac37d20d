"""``handover dataset fingertips``: wrist-camera frames from the simulated lab, as Pascal VOC.

Writes the layout labelImg and the VOC tools know::

    OUT/JPEGImages/d03_pull_004_2.jpg
    OUT/Annotations/d03_pull_004_2.xml      (labelImg's XML: "thumb" and "finger" boxes)
    OUT/DepthImages/d03_pull_004_2.png      (registered depth, 16-bit millimetres)
    OUT/ImageSets/Main/train.txt, val.txt, test.txt  (split by subject: validation d08 and
                                            the test subjects d09, d10 held out)
    OUT/frames.jsonl                        (per frame: subject, action, grasp, object, t,
                                            hand shape, boxes, tips)

Every frame has its own random look (skin tone, sleeve, bottle colour and texture,
background, lighting, an occluder now and then, exposure, blur, noise; see
:mod:`sim.looks`). The same arguments write the same files. A lab's own photos, annotated
with labelImg, go into the same folders (and a line in train.txt) to train on them too.
``--objects`` draws what the robot holds from the catalogue per trial (hold one out by
leaving it off), ``--vary-hands`` shapes and gloves the hands, ``--hand-model mesh`` gives
them the human shape.
"""

import argparse
import dataclasses
import hashlib
import json
import multiprocessing
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from common.objects import DEFAULT_OBJECT, held_object
from services.fingertip_detector import voc
from sim.looks import GLOVE_SHARE
from sim.receiver import ACTIONS, plan_trial, subject

if TYPE_CHECKING:
    from sim.frames import FrameSource

DATASET_SUBJECTS = tuple(f"d{n:02d}" for n in range(1, 11))
TEST_SUBJECTS = ("d09", "d10")
# Every training decision (learning rates, iterations, thresholds) is made on these; the
# test subjects are measured once, sealed.
VALIDATION_SUBJECTS = ("d08",)

_sources: dict[str, "FrameSource"] = {}


def _unit_rng(seed: int, *parts: object) -> np.random.Generator:
    digest = hashlib.sha256(":".join(map(str, (seed, *parts))).encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:8], "little"))


def _render_unit(
    job: tuple[str, str, int, int, int, tuple[int, int], str, str, tuple[str, ...], bool],
) -> list[dict]:
    """All frames of one trial, written to disk; returns their records."""
    subject_id, action, trial_index, frames, seed, size, out, hand_model, objects, vary = job
    from sim.frames import frame_times
    from sim.hand_shape import random_hand_shape

    # The object and the hand's shape come from a stream of their own, so that without
    # them every other draw is what it was.
    varied = _unit_rng(seed, subject_id, action, trial_index, "variation")
    held = objects[int(varied.integers(len(objects)))] if len(objects) > 1 else objects[0]
    shape = random_hand_shape(varied) if vary else None
    source = _source(held, size, hand_model)
    rng = _unit_rng(seed, subject_id, action, trial_index)
    trial = plan_trial(subject(subject_id), action, trial_index)
    grasp = "power" if rng.uniform() < 0.5 else "pinch"
    if grasp not in source.lab.held.grasps:
        grasp = source.lab.held.grasps[0]
    records = []
    root = Path(out)
    intrinsics = source.lab.intrinsics()
    times = frame_times(trial, frames, rng)
    frames_of_trial = source.trial_frames(
        trial, times, grasp, rng=rng, hand_shape=shape, glove_share=GLOVE_SHARE if vary else 0.0
    )
    for number, frame in enumerate(frames_of_trial):
        stem = f"{subject_id}_{action}_{trial_index:03d}_{number}"
        quality = int(rng.integers(75, 96))
        ok, jpeg = cv2.imencode(
            ".jpg", frame.colour[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality]
        )
        if not ok:
            raise RuntimeError(f"JPEG encoding failed for {stem}")
        (root / "JPEGImages" / f"{stem}.jpg").write_bytes(jpeg.tobytes())
        cv2.imwrite(str(root / "DepthImages" / f"{stem}.png"), frame.depth)
        height, width = frame.depth.shape
        boxes = [
            voc.Box(
                tip.name,
                round(tip.box[0]) + 1,  # VOC: 1-based, inclusive
                round(tip.box[1]) + 1,
                round(tip.box[2]),
                round(tip.box[3]),
                truncated=tip.truncated,
            )
            for tip in frame.fingertips
        ]
        annotation = voc.Annotation(
            f"{stem}.jpg",
            width,
            height,
            folder="JPEGImages",
            path=f"JPEGImages/{stem}.jpg",
            boxes=boxes,
        )
        voc.write(annotation, root / "Annotations" / f"{stem}.xml")
        records.append(
            {
                "name": stem,
                **frame.meta,
                "trial": trial_index,
                "hand_shape": None if shape is None else dataclasses.asdict(shape),
                "boxes": [[box.name, box.xmin, box.ymin, box.xmax, box.ymax] for box in boxes],
                "tips_camera": np.round(frame.tips_camera, 5).tolist(),
                "intrinsics": [intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy],
            }
        )
    return records


def _source(held: str, size: tuple[int, int], hand_model: str) -> "FrameSource":
    """This worker's renderer for ``held`` (one lab per object, kept)."""
    from sim.frames import FrameSource

    if held not in _sources:
        _sources[held] = FrameSource(camera_size=size, hand_model=hand_model, held=held)
    return _sources[held]


def _objects(text: str) -> tuple[str, ...]:
    names = tuple(name.strip() for name in text.split(",") if name.strip())
    for name in names:
        held_object(name)  # fails clearly on an unknown name
    if not names:
        raise argparse.ArgumentTypeError("name at least one object")
    return names


def _subjects(text: str) -> tuple[str, ...]:
    names = tuple(name.strip() for name in text.split(",") if name.strip())
    for name in names:
        subject(name)  # fails clearly on an unknown id
    return names


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="handover dataset fingertips", description=__doc__)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--subjects", type=_subjects, default=DATASET_SUBJECTS)
    parser.add_argument("--test-subjects", type=_subjects, default=TEST_SUBJECTS)
    parser.add_argument(
        "--val-subjects",
        type=_subjects,
        default=None,
        help=f"the validation split (default {','.join(VALIDATION_SUBJECTS)} where among "
        "--subjects; '' for none)",
    )
    parser.add_argument(
        "--objects",
        type=_objects,
        default=(DEFAULT_OBJECT,),
        help="what the robot holds out, one drawn per trial (names in common/objects.py)",
    )
    parser.add_argument(
        "--vary-hands",
        action="store_true",
        help="each trial's hand shaped at random (size, fingers, grasp style, thumb) and "
        f"{GLOVE_SHARE:.0%} of the looks gloved (sim/hand_shape.py, sim/looks.py)",
    )
    parser.add_argument(
        "--hand-model",
        choices=("capsules", "mesh"),
        default="capsules",
        help="the receiver's hand: capsules (what the committed model learnt) or the "
        "human-shaped mesh (sim/hand.py)",
    )
    parser.add_argument("--trials", type=int, default=10, help="trials per subject and action")
    parser.add_argument(
        "--first-trial",
        type=int,
        default=0,
        help="the first trial index: a second folder of other trials, to train on both",
    )
    parser.add_argument("--frames-per-trial", type=int, default=4)
    parser.add_argument("--size", default="424x240", help="camera WIDTHxHEIGHT")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args(argv)
    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        parser.error(f"--size {args.size!r}: expected WIDTHxHEIGHT")
    if args.first_trial < 0 or args.trials < 1:
        parser.error("--first-trial must be ≥ 0 and --trials ≥ 1")
    if not set(args.test_subjects) <= set(args.subjects):
        parser.error("--test-subjects must be among --subjects")
    if args.val_subjects is None:
        args.val_subjects = tuple(s for s in VALIDATION_SUBJECTS if s in args.subjects)
    if not set(args.val_subjects) <= set(args.subjects):
        parser.error("--val-subjects must be among --subjects")
    if set(args.val_subjects) & set(args.test_subjects):
        parser.error("--val-subjects and --test-subjects must not share a subject")
    for folder in ("JPEGImages", "Annotations", "DepthImages", "ImageSets/Main"):
        (args.out / folder).mkdir(parents=True, exist_ok=True)
    jobs = [
        (
            name,
            action,
            index,
            args.frames_per_trial,
            args.seed,
            (width, height),
            str(args.out),
            args.hand_model,
            args.objects,
            args.vary_hands,
        )
        for name in args.subjects
        for action in ACTIONS
        for index in range(args.first_trial, args.first_trial + args.trials)
    ]
    from tqdm import tqdm

    records: list[dict] = []
    context = multiprocessing.get_context("spawn")
    with context.Pool(max(1, args.jobs)) as pool:
        for unit in tqdm(pool.imap(_render_unit, jobs), total=len(jobs), unit="trial"):
            records.extend(unit)
    test, validation = set(args.test_subjects), set(args.val_subjects)
    splits: dict[str, list[str]] = {"train": [], "test": []}
    if validation:
        splits["val"] = []
    for record in records:
        subject_id = record["subject"]
        split = "test" if subject_id in test else "val" if subject_id in validation else "train"
        splits[split].append(record["name"])
    for split, names in splits.items():
        (args.out / "ImageSets" / "Main" / f"{split}.txt").write_text(
            "".join(f"{n}\n" for n in names)
        )
    with open(args.out / "frames.jsonl", "w") as handle:
        for record in records:
            handle.write(json.dumps(record) + "\n")
    boxes = sum(len(record["boxes"]) for record in records)
    print(
        f"{len(records)} frames ({len(splits['train'])} train, {len(splits.get('val', []))} "
        f"val, {len(splits['test'])} test), "
        f"{boxes} fingertip boxes → {args.out}",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
