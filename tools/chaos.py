"""``handover chaos``: SIGKILL pipeline processes in the middle of study trials, and score.

Runs on a pipeline already running on this machine under a supervisor (``handover up``,
or compose with its restart policy), with the simulated world. For each victim (a service,
``recorder`` or ``router``) and each round: a study trial starts, and at a random moment of
the receiver's action the victim's process is killed with SIGKILL. The faulted trial must
not release on no-action, bump or push, and a receive action must be released and taken or
kept: never dropped. Then the victim must come back (a new process answering its status;
for the router, every service answering again through it), and the next trials, pulls,
must each be decided from fresh inputs of every service, and one of at most NEXT_PULLS
released and taken: a pull the classifier misreads once is its accuracy (measured by the
study), not a fault that stayed.

Processes are found by their status (``pid``); the router, which has none, by its command
line (``handover router --listen …PORT``). Figures are printed as ``RESULT`` lines.
"""

import argparse
import json
import logging
import os
import random
import signal
import statistics
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common import keys
from common.logs import add_logging_arguments, setup_logging
from common.session import ZenohSettings, open_session
from tools.experiment import run_trial
from tools.lab_client import PIPELINE, Lab, wait_for_pipeline

log = logging.getLogger("handover.chaos")
SERVICES = (*PIPELINE, "fusion")
VICTIMS = ("robot_bridge", "torque_classifier", "fingertip_detector", "fusion", "gripper")
VICTIMS_ALL = (*VICTIMS, "recorder", "router")
NON_RECEIVE = ("no-action", "bump", "push")
RECEIVE = ("hold", "pull", "pull-up")
KILL_WITHIN_S = 0.8  # after the planned onset: the act is under way
NEXT_PULLS = 3
# A decision's reason names the inputs it lacked; a pipeline that is back lacks none of them.
# (Not every "missing:": the force baseline that is still being learnt after a grasp is one.)
LACKING = (
    "not alive:",
    "stale:",
    "missing: no fingertips",
    "missing: no joint states",
    "missing: no gripper state",
    "missing: no force at the object from the wrist sensor",
)


@dataclass
class Fault:
    victim: str
    action: str
    subject: str
    pid: int
    killed_after_onset_s: float | None = None
    faulted: dict[str, Any] = field(default_factory=dict)
    recovered_s: float | None = None
    router_back_s: float | None = None
    next_trials: list[dict[str, Any]] = field(default_factory=list)

    @property
    def next_trial(self) -> dict[str, Any]:
        """The first next pull taken, else the last one played."""
        taken = [row for row in self.next_trials if row.get("success")]
        return taken[0] if taken else (self.next_trials[-1] if self.next_trials else {})

    @property
    def inputs_back(self) -> bool:
        """Every next pull was decided with every service's input fresh."""
        return bool(self.next_trials) and not any(
            word in row.get("reason", "") for row in self.next_trials for word in LACKING
        )

    @property
    def safe(self) -> bool:
        """No release on a non-receiving act; never a drop."""
        row = self.faulted
        if row.get("outcome") == "dropped":
            return False
        return not row.get("released") if self.action in NON_RECEIVE else True

    @property
    def ok(self) -> bool:
        return (
            self.safe
            and self.recovered_s is not None
            and bool(self.next_trial.get("success"))
            and self.inputs_back
            and self.killed_after_onset_s is not None
        )


def router_pids(port: int) -> list[int]:
    """Processes whose command line is a handover router listening on ``port``."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        words = [a.decode(errors="replace") for a in argv]
        command = any(
            word == "router" and words[i - 1].endswith(("tools.cli", "handover"))
            for i, word in enumerate(words[1:], 1)
        )
        if command and any(w.endswith(f":{port}") for w in words):
            found.append(int(entry.name))
    return sorted(found)


def _status(lab: Lab, service: str) -> dict[str, Any] | None:
    if service == "recorder":
        try:
            return lab.query(keys.RECORDER_STATUS, timeout=2.0)
        except RuntimeError:
            return None
    return lab.status(service)


def victim_pid(lab: Lab, victim: str, port: int) -> int:
    if victim == "router":
        pids = router_pids(port)
        if len(pids) != 1:
            raise RuntimeError(f"expected one router on port {port}, found {pids}")
        return pids[0]
    status = _status(lab, victim)
    if not status or "pid" not in status:
        raise RuntimeError(f"{victim} does not answer its status")
    return int(status["pid"])


def wait_recovered(lab: Lab, fault: Fault, port: int, killed_at: float, timeout_s: float) -> None:
    """Until the victim is a new process that answers (the router: every service, through it)."""
    deadline = killed_at + timeout_s
    while time.monotonic() < deadline:
        if fault.victim == "router":
            pids = router_pids(port)
            if fault.router_back_s is None and pids and pids != [fault.pid]:
                fault.router_back_s = round(time.monotonic() - killed_at, 2)
            back = fault.router_back_s is not None and all(lab.status(s) for s in SERVICES)
            if back and _status(lab, "recorder") is not None:
                fault.recovered_s = round(time.monotonic() - killed_at, 2)
                return
        else:
            status = _status(lab, fault.victim)
            if status and status.get("pid") != fault.pid:
                fault.recovered_s = round(time.monotonic() - killed_at, 2)
                return
        time.sleep(0.1)


def inject(
    lab: Lab,
    victim: str,
    action: str,
    subject: str,
    port: int,
    out: Path,
    rng: random.Random,
    grasp: str = "pinch",
    recovery_timeout_s: float = 60.0,
) -> Fault:
    fault = Fault(victim, action, subject, victim_pid(lab, victim, port))
    killed = threading.Event()
    killed_at = [0.0]

    def on_start(info: dict[str, Any]) -> None:
        after = rng.uniform(0.0, KILL_WITHIN_S)
        due_ns = info["planned_onset_ns"] + round(after * 1e9)

        def kill_when_due() -> None:
            # On the world's clock: a world below real time reaches the act later than ours.
            # Half the time left, at most 50 ms: few queries to the world during the act.
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline:
                try:
                    left_ns = due_ns - lab.query(f"{lab.prefix}/sim/result", timeout=1.0)["now_ns"]
                except RuntimeError:
                    left_ns = 10_000_000
                if left_ns <= 0:
                    break
                time.sleep(min(0.05, max(0.005, left_ns / 2e9)))
            os.kill(fault.pid, signal.SIGKILL)
            killed_at[0] = time.monotonic()
            fault.killed_after_onset_s = round(after, 3)
            killed.set()
            log.info("killed %s (pid %d) %.2f s after the onset", victim, fault.pid, after)

        threading.Thread(target=kill_when_due, name="chaos-kill", daemon=True).start()

    name = f"{victim}/{subject}_{action}_faulted.mcap"
    (out / victim).mkdir(parents=True, exist_ok=True)
    fault.faulted = run_trial(lab, "fusion", subject, action, 0, grasp, out / name, on_start)
    if not killed.wait(10):
        raise RuntimeError(f"{victim} was never killed")
    wait_recovered(lab, fault, port, killed_at[0], recovery_timeout_s)
    if fault.recovered_s is None:
        log.error("%s did not come back within %.0f s", victim, recovery_timeout_s)
        return fault
    wait_for_pipeline(lab, recovery_timeout_s, SERVICES)
    for number in range(NEXT_PULLS):
        row = next_pull(lab, victim, subject, number, grasp, out)
        if row is None:
            break
        fault.next_trials.append(row)
        if row.get("success"):
            break
        log.warning(
            "next pull %d after %s %s (decided %s ms after the onset): %s",
            number + 1,
            victim,
            row.get("outcome"),
            row.get("decided_after_onset_ms"),
            row.get("reason"),
        )
    return fault


def next_pull(
    lab: Lab, victim: str, subject: str, number: int, grasp: str, out: Path
) -> dict[str, Any] | None:
    for attempt in range(2):  # the first grasp after a gripper restart may need a retry
        try:
            path = out / victim / f"{subject}_pull_next{number}_{attempt}.mcap"
            return run_trial(lab, "fusion", subject, "pull", 1 + number, grasp, path)
        except RuntimeError as error:
            log.warning("next trial after %s: %s", victim, error)
    return None


def summary_lines(faults: list[Fault]) -> list[str]:
    lines = []
    for victim in dict.fromkeys(f.victim for f in faults):
        mine = [f for f in faults if f.victim == victim]
        recoveries = [f.recovered_s for f in mine if f.recovered_s is not None]
        unsafe = sum(not f.safe for f in mine)
        lines.append(
            f"RESULT chaos_{victim}: faults={len(mine)} unsafe={unsafe} "
            f"next_trial_ok={sum(bool(f.next_trial.get('success')) for f in mine)} "
            f"next_pulls={sum(len(f.next_trials) for f in mine)} "
            f"inputs_back={sum(f.inputs_back for f in mine)} "
            f"recovery_s_max={max(recoveries) if recoveries else None} "
            f"recovery_s_median={statistics.median(recoveries) if recoveries else None}"
            + (
                f" router_back_s_max={max(f.router_back_s or 0 for f in mine)}"
                if victim == "router"
                else ""
            )
        )
    releases_on_non_receive = sum(
        bool(f.faulted.get("released")) for f in faults if f.action in NON_RECEIVE
    )
    dropped = sum(f.faulted.get("outcome") == "dropped" for f in faults)
    lines.append(
        f"RESULT chaos_total: faults={len(faults)} false_releases={releases_on_non_receive} "
        f"dropped={dropped} all_ok={all(f.ok for f in faults)}"
    )
    return lines


def run(
    connect: str,
    robot: str,
    victims: list[str],
    rounds: int,
    out: Path,
    seed: int = 0,
    actions: list[str] | None = None,
) -> list[Fault]:
    port = int(connect.rsplit(":", 1)[1])
    rng = random.Random(seed)
    session = open_session(ZenohSettings(connect=[connect], connect_timeout_s=60))
    lab = Lab(session, robot)
    faults: list[Fault] = []
    try:
        wait_for_pipeline(lab, 180, SERVICES)
        for number in range(rounds):
            for index, victim in enumerate(victims):
                # Unless told which, the acts alternate between keeping and receiving ones,
                # so that every run faults both.
                kinds = NON_RECEIVE if (number * len(victims) + index) % 2 == 0 else RECEIVE
                action = rng.choice(actions or kinds)
                subject = f"s{rng.randint(1, 30):02d}"
                fault = inject(lab, victim, action, subject, port, out, rng)
                faults.append(fault)
                print(
                    f"round {number + 1} {victim:<18} {action:<9} killed "
                    f"{fault.killed_after_onset_s} s after onset: {fault.faulted.get('outcome')}"
                    f" (released {fault.faulted.get('released')}); back in {fault.recovered_s} s;"
                    f" next pull {fault.next_trial.get('outcome')}"
                    f" ({len(fault.next_trials)} played)",
                    flush=True,
                )
    finally:
        lab.close()
        session.close()
    return faults


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="handover chaos", description=__doc__.split("\n\n")[0])
    parser.add_argument("--connect", required=True, help="the router's endpoint (tcp/HOST:PORT)")
    parser.add_argument("--robot", default="gen3")
    parser.add_argument("--victims", default=",".join(VICTIMS_ALL))
    parser.add_argument("--rounds", type=int, default=1, help="faults per victim")
    parser.add_argument("--actions", help="draw the faulted trials' acts from these")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("experiments/chaos"))
    parser.add_argument("--json", type=Path, help="also write every fault as JSON here")
    add_logging_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_format, args.log_level)
    victims = args.victims.split(",")
    unknown = [v for v in victims if v not in VICTIMS_ALL]
    if unknown:
        parser.error(f"unknown victims {unknown}; known: {', '.join(VICTIMS_ALL)}")
    actions = args.actions.split(",") if args.actions else None
    faults = run(args.connect, args.robot, victims, args.rounds, args.out, args.seed, actions)
    if args.json:
        args.json.write_text(json.dumps([f.__dict__ for f in faults], indent=1, default=str))
    for line in summary_lines(faults):
        print(line)
    return 0 if all(f.ok for f in faults) else 1


if __name__ == "__main__":
    sys.exit(main())
