"""``handover experiment``: the thesis's study (LAB.md §6) on the simulated lab.

Everything runs as separate processes talking over Zenoh, exactly as ``handover up`` starts
them: router, world, robot_bridge, gripper, torque_classifier, fingertip_detector, and one
``fusion`` per policy in turn. For each trial the world is reset (the bottle in the hand as
``--grasp`` holds it; pinch, as in the thesis's experiments), the gripper grasps it, the
subject acts, and the outcome is read from the world: success per LAB.md §5 (no-action,
bump, push: not released; hold, pull, pull-up: released and taken by the receiver). Every
trial is recorded to its own MCAP file (``handover/{robot}/**``, with a ``handover.trial``
metadata record).

Part A: each subject applies each of the six actions once per policy. Part B: each subject
receives the object ``--receivings`` times from each of T, T+V, F and F+V (torque, fusion,
force, force+vision); the objective measures are compared pairwise. The report (Markdown,
CSV, plot) is written beside the recordings; see :mod:`tools.study`.

The world renders each trial with its own random look (``--looks random``, the default:
skin, sleeve, object colour and texture, background, lighting, exposure; sim/looks.py), so
the study's camera sees what the detector's training and held-out frames vary over;
``--looks plain`` is the thesis's one lab, as the study ran before 2026-12-17.
``--vary-hands`` also shapes each receiver's hand at random and gloves some (sim/hand_shape.py),
and ``--object`` hands over another object of the catalogue (common/objects.py) with the
gripper and the detector told which.

``--connect ENDPOINT`` runs the trials on a pipeline that is already running (the compose
stack, ``handover up``, services on other machines) and starts nothing: the policy scored
is the one its fusion service runs.

SIGTERM, like Ctrl-C, ends the study between two polls of a trial: the trial's recording
is closed, the services this command started are stopped, the report covers the trials
that finished, and the exit status is 128 + the signal's number.
"""

import argparse
import logging
import signal
import sys
import threading
import time
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import Any

from common import vocabulary
from common.logs import add_logging_arguments, setup_logging
from common.mcap_io import RecordingWriter
from common.objects import CATALOGUE, DEFAULT_OBJECT, held_object
from common.session import ZenohSettings, open_session
from common.vocabulary import Grasp
from tools import study
from tools.lab_client import PIPELINE, Lab, wait_for_pipeline
from tools.launcher import Child, Supervisor, handover_command, plan_children

log = logging.getLogger("handover.experiment")
SETTLE_S = 2.0  # after the planned onset: the latest decision seen came 1.81 s after it
TRANSFER_S = 2.5  # after a release decision: the hand has opened (30 °/s) and let go
SETUP_RETRY_S = 30.0  # a trial's set-up is asked again this long (a restarting router)
# A trial runs on the world's clock, but gives up when that clock has run slower than a
# tenth of ours (or the world stopped answering) for this many times the trial's length.
WALL_LIMIT_FACTOR = 10
PART_B_POLICIES = tuple(p for p in vocabulary.POLICIES if p != vocabulary.Policy.VISION)
PART_B_ACTIONS = ("pull", "pull-up", "hold", "pull", "pull-up")  # the receivings, in turn


def run_trial(
    lab: Lab,
    policy: str,
    subject: str,
    action: str,
    index: int,
    grasp: str,
    path: Path,
    on_start: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """One trial, scored; ``on_start(info)`` is called as the subject's trial begins.

    A query the world does not answer (a router restarting) is asked again until the
    trial's time is up, so a trial survives a fault injected into the pipeline.

    The trial's phases (the act, the settling, the transfer) are timed on the world's
    clock. A simulated world on a loaded CPU runs below real time, and timing its acts on
    the wall clock would end a trial before its receiver had acted.
    """
    # A set-up that fails at once (no answer: the router restarting) is asked again for up
    # to SETUP_RETRY_S, so that three quick refusals do not end the study.
    lab.set_up(grasp, f"{subject} {action}", retry_s=SETUP_RETRY_S)
    with lab.lock:
        lab.decisions = []
        lab.writer = RecordingWriter(path, metadata={"source": "experiment"})
    info = lab.query(f"{lab.prefix}/sim/trial?subject={subject};action={action};index={index}")
    if not info.get("ok"):
        with lab.lock:
            refused, lab.writer = lab.writer, None
        if refused is not None:
            refused.close()
        raise RuntimeError(f"the world refused the trial: {info.get('error')}")
    started = time.monotonic()
    if on_start is not None:
        on_start(info)
    planned_s = (info["planned_onset_ns"] - info["start_ns"]) / 1e9
    trial_s = (info["ends_ns"] - info["start_ns"]) / 1e9
    wall_limit_s = WALL_LIMIT_FACTOR * (trial_s + TRANSFER_S) + 30
    decided: float | None = None  # when the first release decision was seen
    result: dict[str, Any] = {"object": "robot"}
    while True:
        time.sleep(0.05)
        waited = time.monotonic() - started
        try:
            result = lab.query(f"{lab.prefix}/sim/result", timeout=2.0)
        except RuntimeError:
            if waited < wall_limit_s:
                continue
            raise
        elapsed = (result["now_ns"] - info["start_ns"]) / 1e9  # the world's clock
        if waited >= wall_limit_s:
            raise RuntimeError(
                f"the world's clock ran {elapsed:.1f} s of the trial in {waited:.0f} s"
            )
        with lab.lock:
            releasing = any(d.release for d in lab.decisions)
        if (releasing or result.get("released_ns") is not None) and decided is None:
            decided = elapsed
        if result["object"] in ("human", "dropped"):
            break
        if decided is not None:
            if elapsed - decided >= TRANSFER_S:
                break  # released, and the object never left: the gripper did not open
        elif elapsed >= planned_s + SETTLE_S:
            break
        if elapsed >= trial_s + TRANSFER_S:
            break
    with lab.lock:
        writer, lab.writer = lab.writer, None
        decisions = list(lab.decisions)
    row = study.score(policy, subject, action, index, info, result, decisions)
    assert writer is not None
    writer.add_trial_metadata(
        subject=subject,
        action=action,
        trial=index,
        policy=policy,
        source="sim-experiment",
        onset_ns=info.get("onset_ns"),
        outcome=row["outcome"],
        success=row["success"],
    )
    writer.close()
    return row


def start_fusion(supervisor: Supervisor, robot: str, connect: str, policy: str, lab: Lab) -> Child:
    child = Child("fusion", handover_command("fusion", "--robot", robot, "--connect", connect))
    child.argv += ["--policy", policy]
    child.start()
    supervisor.children.append(child)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        status = lab.status("fusion")
        if status and status.get("policy") == policy:
            return child
        time.sleep(0.2)
    raise RuntimeError(f"fusion --policy {policy} did not come up")


def stop_child(supervisor: Supervisor, child: Child) -> None:
    supervisor.children.remove(child)
    Supervisor([child], supervisor.stop).stop_all()


def run_policy(
    lab: Lab,
    policy: str,
    plan: list[tuple[str, str, int]],
    grasp: str,
    out: Path,
    rows: list[dict[str, Any]],
    total: int,
) -> None:
    """Every trial of the plan under one policy; rows are appended as they finish."""
    for subject, action, index in plan:
        name = f"{policy.replace('+', '_')}/{subject}_{action}_{index:03d}.mcap"
        row = run_trial(lab, policy, subject, action, index, grasp, out / name)
        rows.append(row)
        print(study.progress_line(row, len(rows), total), flush=True)
    study.note_fusion_status(rows, policy, lab.status("fusion") or {})


def run_attached(
    connect: str,
    robot: str,
    policies: list[str] | None,
    plan: list[tuple[str, str, int]],
    grasp: str,
    out: Path,
    rows: list[dict[str, Any]],
    timeout_s: float = 300.0,
) -> str:
    """The plan on a running pipeline, its rows appended to ``rows``; returns fusion's policy."""
    session = open_session(ZenohSettings(connect=[connect], connect_timeout_s=timeout_s))
    lab = Lab(session, robot)
    try:
        wait_for_pipeline(lab, timeout_s, (*PIPELINE, "fusion"))
        policy = str((lab.status("fusion") or {}).get("policy"))
        if policies and policies != [policy]:
            raise RuntimeError(f"the running fusion's policy is {policy}, not {policies}")
        print(f"attached to {connect}: fusion runs policy {policy}; {len(plan)} trials")
        print(f"recordings and report: {out}", flush=True)
        run_policy(lab, policy, plan, grasp, out, rows, len(plan))
    finally:
        lab.close()
        session.close()
    return policy


class Interrupted:
    """Turns SIGTERM into the KeyboardInterrupt Ctrl-C raises, and keeps which one came."""

    def __init__(self) -> None:
        self.signum: int | None = None
        signal.signal(signal.SIGTERM, self._raise)
        signal.signal(signal.SIGINT, self._raise)

    def _raise(self, signum: int, _frame: object) -> None:
        if self.signum is None:
            self.signum = signum
            raise KeyboardInterrupt
        # A second signal while the services are being stopped: give up at once.
        signal.signal(signum, signal.SIG_DFL)
        signal.raise_signal(signum)

    def exit_status(self, done: int, planned: int) -> int:
        assert self.signum is not None
        name = signal.Signals(self.signum).name
        print(
            f"handover experiment: {name}: stopped after {done} of {planned} trials",
            file=sys.stderr,
        )
        return 128 + self.signum


def pipeline_options(args: argparse.Namespace) -> dict[str, list[str]]:
    """The world's and the gripper's arguments for the study's looks, hands and object."""
    world = ["--looks", args.looks, "--object", args.object]
    if args.vary_hands:
        world.append("--vary-hands")
    return {"world": world, "gripper": ["--object", args.object]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="handover experiment",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--part", choices=("a", "b"), default="a")
    parser.add_argument("--subjects", type=int, default=30, help="s01 … sNN (at most 30)")
    parser.add_argument("--policies", help="comma separated (default: all of the part's)")
    parser.add_argument("--receivings", type=int, default=5, help="part B: per policy")
    parser.add_argument(
        "--grasp", choices=[str(g) for g in vocabulary.HOLDING_GRASPS], default=Grasp.PINCH
    )
    parser.add_argument(
        "--looks",
        choices=("random", "plain"),
        default="random",
        help="random: each trial its own look (sim/looks.py); plain: the thesis's lab",
    )
    parser.add_argument(
        "--vary-hands",
        action="store_true",
        help="each receiver's hand shaped at random, some gloved (sim/hand_shape.py)",
    )
    parser.add_argument(
        "--object",
        choices=list(CATALOGUE),
        default=DEFAULT_OBJECT,
        help="what the robot hands over (common/objects.py)",
    )
    parser.add_argument("--robot", default="gen3")
    parser.add_argument("--listen", default="tcp/127.0.0.1:7447")
    parser.add_argument("--out", type=Path, help="folder for recordings and the report")
    parser.add_argument(
        "--connect",
        metavar="ENDPOINT",
        help="use the pipeline running there; start nothing (its world's looks, hands and "
        "object are its own)",
    )
    add_logging_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_format, args.log_level)
    if not 1 <= args.subjects <= 30:
        parser.error("--subjects must be 1 … 30 (the study's subjects s01 … s30)")
    if args.grasp not in held_object(args.object).grasps:
        parser.error(
            f"the {args.object} is held in {' or '.join(held_object(args.object).grasps)} "
            f"only, not {args.grasp}"
        )
    default = study.PART_A_POLICIES if args.part == "a" else PART_B_POLICIES
    policies = args.policies.split(",") if args.policies else list(default)
    unknown = [p for p in policies if p not in study.PART_A_POLICIES]
    if unknown:
        parser.error(f"unknown policies {unknown}; known: {', '.join(study.PART_A_POLICIES)}")
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    out: Path = args.out or Path("experiments") / f"part-{args.part}-{stamp}"
    out.mkdir(parents=True, exist_ok=True)
    subjects = [f"s{i:02d}" for i in range(1, args.subjects + 1)]
    if args.part == "a":
        plan = [(s, a, 0) for s in subjects for a in vocabulary.ACTION_LABELS]
    else:
        plan = [(s, PART_B_ACTIONS[i % 5], i) for s in subjects for i in range(args.receivings)]
    interrupted = Interrupted()
    conditions = f"{args.object}, {args.grasp} grasp, looks {args.looks}" + (
        ", hands varied" if args.vary_hands else ""
    )
    if args.connect:
        conditions = f"{args.grasp} grasp, the world of the pipeline at {args.connect}"
        began = time.monotonic()
        rows: list[dict[str, Any]] = []
        try:
            policy = run_attached(
                args.connect,
                args.robot,
                args.policies.split(",") if args.policies else None,
                plan,
                args.grasp,
                out,
                rows,
            )
        except (RuntimeError, ConnectionError) as error:
            print(f"handover experiment: {error}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            if rows:
                policies = [str(rows[0]["policy"])]
                study.write_report(
                    out, args.part, rows, policies, time.monotonic() - began, conditions
                )
            return interrupted.exit_status(len(rows), len(plan))
        report = study.write_report(
            out, args.part, rows, [policy], time.monotonic() - began, conditions
        )
        print(f"\n{report}\n\n{len(rows)} trials; report {out / 'report.md'}")
        return 0
    connect = args.listen.replace("0.0.0.0", "127.0.0.1")
    children = plan_children(
        args.robot, args.listen, connect, services=list(PIPELINE), extra=pipeline_options(args)
    )
    supervisor = Supervisor(children, threading.Event())
    watcher = threading.Thread(target=supervisor.supervise, daemon=True)
    total = len(plan) * len(policies)
    print(f"part {args.part}: {len(subjects)} subjects, {total} trials, policies {policies}")
    print(f"the lab: {conditions}")
    print(f"recordings and report: {out}")
    began = time.monotonic()
    rows = []
    try:
        supervisor.start_all()
        watcher.start()
        try:
            session = open_session(ZenohSettings(connect=[connect], connect_timeout_s=30))
            lab = Lab(session, args.robot)
            try:
                wait_for_pipeline(lab)
                for policy in policies:
                    fusion = start_fusion(supervisor, args.robot, connect, policy, lab)
                    try:
                        run_policy(lab, policy, plan, args.grasp, out, rows, total)
                    finally:
                        stop_child(supervisor, fusion)
            finally:
                lab.close()
                session.close()
        finally:
            supervisor.stop.set()
            supervisor.stop_all()
    except KeyboardInterrupt:
        if rows:
            study.write_report(out, args.part, rows, policies, time.monotonic() - began, conditions)
        return interrupted.exit_status(len(rows), total)
    elapsed = time.monotonic() - began
    report = study.write_report(out, args.part, rows, policies, elapsed, conditions)
    print()
    print(report)
    print(
        f"\n{len(rows)} trials in {elapsed / 60:.1f} min; report {out / 'report.md'}, "
        f"trials {out / 'trials.csv'}, recordings {out}/<policy>/*.mcap"
    )
    return 0
