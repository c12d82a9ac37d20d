"""``handover dataset torque``: trials in, 1 s onset windows out (an ``.npz``).

Sources: the collect tool's MCAP trials (labels from their ``handover.trial`` record), and
ROS 1 (``.bag``) or ROS 2 (a bag folder) recordings of ``sensor_msgs/JointState``, one
trial per bag as the thesis's lab recorded them, read with ``rosbags`` (no ROS needed);
their labels come from the file or folder name (``pull/s03_trial_07.bag``,
``subject3_pull_07.bag``). Each trial is resampled to 40 Hz, its onset found (see
:mod:`.onset`), and the window taken. A trial of a receiving or disturbing action without
an onset is reported and left out; a no-action trial has its window taken at 1.5 s (its
onset, if noise fires one, is reported too).

The onset rule's per-joint thresholds are calibrated on the sources' own no-action trials
(at least 20 of them; ``--onset default`` takes the simulated lab's rule instead), and
saved with the windows, so the model trained on them carries the rule to the live service.
"""

import argparse
import json
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from common import schemas, vocabulary
from common.mcap_io import read_metadata, read_recording
from services.torque_classifier.onset import (
    DEFAULT_RULE,
    RATE_HZ,
    WINDOW,
    OnsetRule,
    Z,
    calibrate,
    onset_index,
    resample,
    window_at,
)

NO_ACTION_WINDOW_S = 1.5
MIN_QUIET_TRIALS = 20
LABELS = vocabulary.ACTION_LABELS


@dataclass
class Trial:
    source: str
    subject: str
    action: str
    trial: int
    stamps_ns: np.ndarray
    effort: np.ndarray  # N × 7, joint_1 … joint_7
    true_onset_ns: int | None = None


@dataclass
class Dataset:
    windows: list[np.ndarray] = field(default_factory=list)
    rows: list[dict] = field(default_factory=list)
    skipped: list[dict] = field(default_factory=list)
    rule: OnsetRule = DEFAULT_RULE
    rule_source: str = "default"

    def save(self, path: Path) -> None:
        np.savez_compressed(
            path,
            windows=np.asarray(self.windows, dtype=np.float32).reshape(-1, 7, WINDOW),
            labels=np.array([LABELS.index(r["action"]) for r in self.rows], dtype=np.int64),
            label_names=np.array(LABELS),
            subjects=np.array([r["subject"] for r in self.rows]),
            trials=np.array([r["trial"] for r in self.rows], dtype=np.int64),
            sources=np.array([r["source"] for r in self.rows]),
            onset_ns=np.array([r["onset_ns"] for r in self.rows], dtype=np.int64),
            onset_error_ms=np.array([r["onset_error_ms"] for r in self.rows], dtype=float),
            rate_hz=RATE_HZ,
            onset_rule=json.dumps(self.rule.to_dict()),
            onset_rule_source=self.rule_source,
            skipped=json.dumps(self.skipped),
        )


def label_from_path(path: Path) -> tuple[str, str, int]:
    """(subject, action, trial) from a name like ``pull/s03_trial_07.bag``."""
    text = "/".join(path.parts[-3:]).lower()
    action = next(
        (
            a
            for a in sorted(LABELS, key=len, reverse=True)
            if re.search(rf"(^|[/_\-.]){re.escape(a)}($|[/_\-.])", text)
        ),
        None,
    )
    if action is None:
        raise ValueError(f"{path}: no action label ({', '.join(LABELS)}) in its name")
    subject = re.search(r"(?:^|[/_\-])((?:subject|subj|s|d)[_-]?\d+)", text)
    numbers = re.findall(r"\d+", path.stem)
    return (
        subject.group(1).replace("_", "").replace("-", "") if subject else "unknown",
        action,
        int(numbers[-1]) if numbers else 0,
    )


def read_mcap_trial(path: Path) -> Trial:
    meta = read_metadata(path) or {}
    stamps, effort = [], []
    for message in read_recording(path):
        if not message.key.endswith("/joint_states"):
            continue
        state = schemas.decode(message.payload, schemas.JointState)
        stamps.append(state.stamp_ns)
        effort.append(state.effort)
    if meta.get("action"):
        subject, action, trial = meta["subject"], meta["action"], int(meta.get("trial") or 0)
    else:
        subject, action, trial = label_from_path(path)
    onset = meta.get("onset_ns")
    return Trial(
        str(path),
        subject,
        action,
        trial,
        np.asarray(stamps, dtype=np.int64),
        np.asarray(effort, dtype=float).reshape(-1, 7),
        int(onset) if onset else None,
    )


def read_bag_trial(path: Path) -> Trial:
    from rosbags.highlevel import AnyReader

    subject, action, trial = label_from_path(path)
    stamps, effort = [], []
    with AnyReader([path]) as reader:
        connections = [c for c in reader.connections if c.msgtype == "sensor_msgs/msg/JointState"]
        if not connections:
            raise ValueError(f"{path}: no sensor_msgs/JointState topic")
        for connection, _, raw in reader.messages(connections=connections):
            message: Any = reader.deserialize(raw, connection.msgtype)
            order = {name: i for i, name in enumerate(message.name)}
            if not set(schemas.JOINT_NAMES) <= order.keys():
                continue  # e.g. the gripper's joint states on the same topic
            stamp = message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec
            stamps.append(stamp)
            effort.append([message.effort[order[n]] for n in schemas.JOINT_NAMES])
    return Trial(
        str(path),
        subject,
        action,
        trial,
        np.asarray(stamps, dtype=np.int64),
        np.asarray(effort, dtype=float).reshape(-1, 7),
    )


def find_trials(sources: list[Path]) -> list[Path]:
    found: list[Path] = []
    for source in sources:
        if source.is_file() or (source / "metadata.yaml").is_file():
            found.append(source)
        elif source.is_dir():
            for path in sorted(source.rglob("*")):
                if (
                    path.suffix in (".mcap", ".bag")
                    and not (path.parent / "metadata.yaml").exists()
                ) or (path.is_dir() and (path / "metadata.yaml").is_file()):
                    found.append(path)
        else:
            raise FileNotFoundError(source)
    return found


def read_trial(path: Path) -> Trial:
    if path.suffix == ".mcap" and not (path.parent / "metadata.yaml").exists():
        return read_mcap_trial(path)
    return read_bag_trial(path)


@dataclass
class Resampled:
    base: dict
    grid: np.ndarray
    effort: np.ndarray  # 40 Hz × 7
    true_onset_ns: int | None


def resample_trial(dataset: Dataset, trial: Trial) -> Resampled | None:
    base = {
        "source": trial.source,
        "subject": trial.subject,
        "action": trial.action,
        "trial": trial.trial,
    }
    if len(trial.stamps_ns) < 2:
        dataset.skipped.append({**base, "reason": "fewer than 2 joint states"})
        return None
    order = np.argsort(trial.stamps_ns, kind="stable")
    stamps, unique = np.unique(trial.stamps_ns[order], return_index=True)
    grid, effort = resample(stamps, trial.effort[order][unique])
    return Resampled(base, grid, effort, trial.true_onset_ns)


def add_trial(dataset: Dataset, trial: Resampled) -> None:
    base, grid, effort = trial.base, trial.grid, trial.effort
    onset = onset_index(effort, dataset.rule)
    if base["action"] == "no-action":
        if onset is not None:
            dataset.skipped.append({**base, "reason": f"noise onset at sample {onset}, kept"})
        onset = int(NO_ACTION_WINDOW_S * RATE_HZ)
    elif onset is None:
        dataset.skipped.append({**base, "reason": f"no onset ({dataset.rule_source} rule)"})
        return
    window = window_at(effort, onset)
    if window is None:
        dataset.skipped.append({**base, "reason": "onset too late for a whole window"})
        return
    error_ms = (
        float("nan")
        if trial.true_onset_ns is None or base["action"] == "no-action"
        else (int(grid[onset]) - trial.true_onset_ns) / 1e6
    )
    dataset.windows.append(window)
    dataset.rows.append({**base, "onset_ns": int(grid[onset]), "onset_error_ms": error_ms})


def build(sources: list[Path], rule: OnsetRule | None = None, z: float = Z) -> Dataset:
    """Windows from every trial; ``rule`` None: calibrated on the no-action trials."""
    from tqdm import tqdm

    dataset = Dataset()
    trials: list[Resampled] = []
    for path in tqdm(find_trials(sources), desc="trials", unit="trial"):
        try:
            read = resample_trial(dataset, read_trial(path))
        except (ValueError, OSError) as error:
            dataset.skipped.append({"source": str(path), "reason": f"unreadable: {error}"})
            continue
        if read is not None:
            trials.append(read)
    quiet = [t.effort for t in trials if t.base["action"] == "no-action"]
    if rule is not None:
        dataset.rule, dataset.rule_source = rule, "given"
    elif len(quiet) >= MIN_QUIET_TRIALS:
        dataset.rule = calibrate(quiet, z)
        dataset.rule_source = f"calibrated on {len(quiet)} no-action trials, z = {z}"
    else:
        dataset.rule_source = (
            f"default: {len(quiet)} no-action trials, fewer than {MIN_QUIET_TRIALS} to calibrate"
        )
    for trial in trials:
        add_trial(dataset, trial)
    return dataset


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="handover dataset torque",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--from", dest="sources", type=Path, nargs="+", required=True)
    parser.add_argument("-o", "--out", type=Path, required=True)
    parser.add_argument(
        "--onset",
        choices=("calibrate", "default"),
        default="calibrate",
        help="calibrate the onset rule on the no-action trials, or take the simulated lab's",
    )
    parser.add_argument("--onset-z", type=float, default=Z, help="thresholds: z × quiet p99")
    args = parser.parse_args(argv)
    dataset = build(args.sources, DEFAULT_RULE if args.onset == "default" else None, args.onset_z)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    dataset.save(args.out)
    print(f"onset rule ({dataset.rule_source}): {json.dumps(dataset.rule.to_dict())}")
    counts = {a: sum(r["action"] == a for r in dataset.rows) for a in LABELS}
    errors = [r["onset_error_ms"] for r in dataset.rows if not np.isnan(r["onset_error_ms"])]
    print(f"{len(dataset.rows)} windows → {args.out}: {counts}")
    if errors:
        print(
            f"onset − true onset: median {np.median(errors):.0f} ms, "
            f"p95 {np.percentile(np.abs(errors), 95):.0f} ms"
        )
    left_out = [s for s in dataset.skipped if not s["reason"].endswith("kept")]
    print(
        f"{len(left_out)} trials left out, {len(dataset.skipped) - len(left_out)} kept with "
        "a note:",
        file=sys.stderr,
    )
    for entry in dataset.skipped:
        print(f"  {entry.get('source')}: {entry['reason']}", file=sys.stderr)
    return 0
