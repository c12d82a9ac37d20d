"""``handover collect``: the thesis's data-collection tool, one labelled MCAP per trial.

Live (``--action A --subject S --trials N -o DIR``): for each trial, the recording of
``handover/{robot}/**`` runs for 4.5 s while the receiver acts. On the simulated lab the
world's receiver performs the action (the arm is reset first); on a real robot the tool
prompts and a person acts. Batch (``--batch``): LAB.md §6's torque dataset (10 dataset
subjects × 6 actions × 100 trials by default) with the same physics code, in worker
processes, faster than real time and without Zenoh.

Files: ``DIR/<action>/<subject>_<action>_<trial>.mcap``, laid out like the recorder's
(``handover/{robot}/joint_states`` messages, msgpack), with a ``handover.trial`` metadata
record naming subject, action, trial, source and (in sim) the true onset.
"""

import argparse
import hashlib
import json
import multiprocessing
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

import zenoh
from tqdm import tqdm

from common import keys, schemas, vocabulary
from common.logs import add_logging_arguments, setup_logging
from common.mcap_io import RecordingWriter
from common.session import add_zenoh_arguments, open_session, settings_from_args

TRIAL_S = 4.5
BASE_STAMP_NS = 1_700_000_000_000_000_000  # batch trials' clock starts here


def trial_path(out: Path, subject: str, action: str, trial: int) -> Path:
    return out / action / f"{subject}_{action}_{trial:03d}.mcap"


# ---- batch ----------------------------------------------------------------------------------
_lab: Any = None


def trial_seed(subject_id: str, action: str, index: int) -> int:
    digest = hashlib.sha256(f"sensors/{subject_id}/{action}/{index}".encode()).digest()
    return int.from_bytes(digest[:8], "little")


def _batch_trial(task: tuple[str, str, int, str, float, str]) -> tuple[str, int]:
    """One trial in a worker process (the Lab is built once per worker)."""
    global _lab
    subject_id, action, index, out, rate_hz, robot = task
    from sim.lab import Lab
    from sim.receiver import plan_trial, subject
    from sim.trial import run_batch_trial

    if _lab is None:
        _lab = Lab()
    trial = plan_trial(subject(subject_id), action, index)
    # Seeded by the trial itself, so the data set is the same whichever worker runs what.
    samples = run_batch_trial(_lab, trial, rate_hz, seed=trial_seed(subject_id, action, index))
    start_ns = BASE_STAMP_NS + index * 10_000_000_000
    onset_ns = None if action == "no-action" else start_ns + round(trial.onset_s * 1e9)
    path = trial_path(Path(out), subject_id, action, index)
    writer = RecordingWriter(path, metadata={"source": "sim-batch"})
    key = keys.topic_key(robot, "joint_states")
    for seq, sample in enumerate(samples):
        # To the microsecond: the lab's float clock carries rounding noise of its history.
        stamp = start_ns + round(sample.t * 1e6) * 1000
        message = schemas.JointState(
            stamp_ns=stamp,
            seq=seq,
            robot=robot,
            name=list(schemas.JOINT_NAMES),
            position=sample.position.tolist(),
            velocity=sample.velocity.tolist(),
            effort=sample.effort.tolist(),
        )
        writer.write(key, schemas.encode(message), stamp)
    writer.add_trial_metadata(
        subject=subject_id,
        action=action,
        trial=index,
        source="sim-batch",
        onset_ns=onset_ns,
        rate_hz=rate_hz,
    )
    writer.close()
    return str(path), len(samples)


def run_batch(
    out: Path,
    subjects: list[str],
    actions: list[str],
    trials: int,
    workers: int,
    rate_hz: float,
    robot: str,
) -> int:
    tasks = [
        (s, a, i, str(out), rate_hz, robot)
        for s in subjects
        for a in actions
        for i in range(trials)
    ]
    started = time.monotonic()
    context = multiprocessing.get_context("spawn")  # MuJoCo state never crosses a fork
    with context.Pool(workers) as pool:
        for _ in tqdm(
            pool.imap_unordered(_batch_trial, tasks, chunksize=4),
            total=len(tasks),
            desc="trials",
            unit="trial",
        ):
            pass
    elapsed = time.monotonic() - started
    print(
        f"{len(tasks)} trials in {elapsed:.1f} s ({len(tasks) / elapsed:.2f} trials/s) "
        f"with {workers} workers → {out}"
    )
    return 0


# ---- live -----------------------------------------------------------------------------------
def _query(session: zenoh.Session, selector: str, timeout: float = 5.0) -> dict[str, Any]:
    for reply in session.get(selector, timeout=timeout):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
    raise RuntimeError(f"no answer on {selector} (is `handover world` running?)")


def run_live(
    session: zenoh.Session,
    robot: str,
    out: Path,
    subject_id: str,
    action: str,
    trials: int,
    first: int,
    sim: bool,
) -> int:
    prefix = keys.robot_prefix(robot)
    for index in tqdm(range(first, first + trials), desc=f"{subject_id} {action}", unit="trial"):
        path = trial_path(out, subject_id, action, index)
        if sim:
            _query(session, f"{prefix}/sim/reset")
        else:
            input(f"\ntrial {index}: receiver {subject_id}, perform '{action}'; Enter starts ")
        writer = RecordingWriter(path, metadata={"source": "sim-live" if sim else "live"})
        lock = threading.Lock()

        def on_sample(
            sample: zenoh.Sample, writer: RecordingWriter = writer, lock: threading.Lock = lock
        ) -> None:
            received = time.time_ns()
            with lock:
                writer.write(
                    str(sample.key_expr), sample.payload.to_bytes(), received, str(sample.encoding)
                )

        subscriber = session.declare_subscriber(f"{prefix}/**", on_sample)
        info = (
            _query(
                session, f"{prefix}/sim/trial?subject={subject_id};action={action};index={index}"
            )
            if sim
            else {}
        )
        if sim and not info.get("ok"):
            subscriber.undeclare()
            raise RuntimeError(f"the world refused the trial: {info.get('error')}")
        time.sleep(TRIAL_S)
        subscriber.undeclare()
        with lock:
            writer.add_trial_metadata(
                subject=subject_id,
                action=action,
                trial=index,
                source="sim-live" if sim else "live",
                onset_ns=info.get("onset_ns"),
                rate_hz=None,
            )
            writer.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="handover collect",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("-o", "--out", type=Path, required=True)
    parser.add_argument("--robot", default=os.environ.get("HANDOVER_ROBOT", keys.DEFAULT_ROBOT))
    parser.add_argument("--action", choices=vocabulary.ACTION_LABELS)
    parser.add_argument("--subject")
    parser.add_argument("--trials", type=int, default=None, help="per subject and action")
    parser.add_argument("--first", type=int, default=0, help="number of the first trial")
    parser.add_argument("--real", action="store_true", help="a real robot: prompt per trial")
    parser.add_argument("--batch", action="store_true", help="generate without Zenoh")
    parser.add_argument("--subjects", help="batch: comma separated (default d01…d10)")
    parser.add_argument("--actions", help="batch: comma separated (default all six)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--rate", type=float, default=40.0, help="batch: joint-state rate (Hz)")
    add_zenoh_arguments(parser)
    add_logging_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_format, args.log_level)
    if args.batch:
        from sim.receiver import DATASET_SUBJECTS

        subjects = args.subjects.split(",") if args.subjects else list(DATASET_SUBJECTS)
        actions = args.actions.split(",") if args.actions else list(vocabulary.ACTION_LABELS)
        unknown = [a for a in actions if a not in vocabulary.ACTION_LABELS]
        if unknown:
            parser.error(f"unknown actions {unknown}")
        return run_batch(
            args.out, subjects, actions, args.trials or 100, args.workers, args.rate, args.robot
        )
    if not args.action or not args.subject:
        parser.error("live collection needs --action and --subject (or use --batch)")
    session = open_session(settings_from_args(args))
    try:
        return run_live(
            session,
            args.robot,
            args.out,
            args.subject,
            args.action,
            args.trials or 1,
            args.first,
            sim=not args.real,
        )
    except RuntimeError as error:
        print(f"handover collect: {error}", file=sys.stderr)
        return 2
    finally:
        session.close()
