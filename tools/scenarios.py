"""``handover scenarios``: the adversarial scenario suite, through the real classifier and fusion.

Each scenario (sim/scenarios.py) is one handover with the outcome a safe controller must
give: keep the object through pushes held for seconds with a wandering force, a push let go
and pushed again, two bumps, a bump and a push, a quiet receiver, a grasp let go; release on
a pull or hold that follows a bump or a push, never before that receiving act begins. This
command starts a Zenoh router on a free loopback port, one ``torque_classifier`` and one
``fusion`` (``--policy``, fusion by default) serving ``--robots`` robots, and plays the
robots from one process (tools/scenario_play.py): their arms at 40 Hz with the lab's
simulated torques, their grippers, and a detector that sees a wrapped hand throughout, the
worst case for vision.

``--runs`` scenario runs go through the catalogue in turn, each by the next subject of the
population: ``dev`` (sc01–sc30), the one this command runs unless ``--population`` names
``spent`` (every spent sealed round's subjects) or ``roundN`` (spent round N's, its sealed
run's plan replayed: development data once spent); ``sealed`` (the round of
``SEALED_ROUND``: tb01–tb30 next; sz01–sz30 were spent at 4cd6aa9, sy01–sy30 at 59aa8c0,
sx01–sx30 at c7752d0, sw01–sw30 at 2e0a71d, sv01–sv30 at b949f09, su01–su30 at fce4952,
st01–st30 at 908e55c, ss01–ss30 at d25730b, sr01–sr30 at f1aec6a, sq01–sq30 at
646f9c1, sp01–sp30 at cbc5866, so01–so30 at b97c3fc, sn01–sn30 at aa32471, sm01–sm30 at
41c6979, sl01–sl30 at 7a5cf9c, sk01–sk30 at 4206940, sj01–sj30 at 0df5bdd, si01–si30 at
ad73bd2, sh01–sh30 at e24b04c, sg01–sg30 at 5caa88b, sf01–sf30 at 3b3e068, se01–se30 at
b05db6a, sd01–sd30 at 54864a7, sb01–sb30 at 26254d5, sa01–sa30 at 828c678,
ta01–ta30 at 9f2fac0) is reported once, from a committed tree, by ``bench/bench_scenarios.py``.
Targets (issue 18): no false release in ≥ 500 runs, and ≥ 99 % of receiving acts released.
The report (``REPORT.md``, ``runs.csv``, ``summary.json`` in ``--out``) gives each
scenario's outcomes and the latency of each receiving one, from its act's first force
sample to the release decision's arrival.

``--detector real`` plays each scenario in the simulated world instead, through the whole
pipeline with the real fingertip detector on the rendered frames (tools/scenario_world.py):
one robot, in real time, so a few runs of each scenario rather than hundreds.

Exit status: 0 when the suite ran (whatever it found), 1 when the pipeline did not come up.
"""

import argparse
import logging
import multiprocessing
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from common import keys
from common.logs import add_logging_arguments, setup_logging
from common.session import ZenohSettings, open_session
from common.vocabulary import POLICIES
from sim.scenarios import CATALOGUE, NAMES, Scenario, plan_scenario
from tools.launcher import Supervisor, free_port, plan_children
from tools.scenario_play import Player, RobotPlay, Run, _simulate_job
from tools.scenario_report import report, summarise, write
from tools.scenario_world import run_in_world

log = logging.getLogger("handover.scenarios")
# Each sealed round is run once (one commit, both detectors), then spent.
SEALED_ROUNDS = {
    1: tuple(f"sz{i:02d}" for i in range(1, 31)),  # at 4cd6aa9 (played), 1b493c1 (real)
    2: tuple(f"sy{i:02d}" for i in range(1, 31)),  # at 59aa8c0 (played), 244dbcb (real)
    3: tuple(f"sx{i:02d}" for i in range(1, 31)),  # at c7752d0 (played), f233d36 (real)
    4: tuple(f"sw{i:02d}" for i in range(1, 31)),  # at 2e0a71d (played), b25f29e (real)
    5: tuple(f"sv{i:02d}" for i in range(1, 31)),  # at b949f09 (played), 350defb (real)
    6: tuple(f"su{i:02d}" for i in range(1, 31)),  # at fce4952 (played), 6bc8d29 (real)
    7: tuple(f"st{i:02d}" for i in range(1, 31)),  # at 908e55c (played), bfc9510 (real)
    8: tuple(f"ss{i:02d}" for i in range(1, 31)),  # at d25730b (played), 9cc0946 (real)
    9: tuple(f"sr{i:02d}" for i in range(1, 31)),  # at f1aec6a (played), 12c57c2 (real)
    10: tuple(f"sq{i:02d}" for i in range(1, 31)),  # 646f9c1 (played), 2e78b0c (wrist), 9b5c6ee
    11: tuple(f"sp{i:02d}" for i in range(1, 31)),  # at cbc5866 (played), the real detector
    12: tuple(f"so{i:02d}" for i in range(1, 31)),  # at b97c3fc (played), 91daadb (real)
    13: tuple(f"sn{i:02d}" for i in range(1, 31)),  # at aa32471 (played), a1a27c2 (real)
    14: tuple(f"sm{i:02d}" for i in range(1, 31)),  # at 41c6979 (played), cb1bffc (real)
    15: tuple(f"sl{i:02d}" for i in range(1, 31)),  # at 7a5cf9c (played), 68b514a (real)
    16: tuple(f"sk{i:02d}" for i in range(1, 31)),  # at 4206940 (played), ed27584 (real)
    17: tuple(f"sj{i:02d}" for i in range(1, 31)),  # at 0df5bdd (played), 134c45a (real)
    18: tuple(f"si{i:02d}" for i in range(1, 31)),  # at ad73bd2 (played), 5eefe03 (real)
    19: tuple(f"sh{i:02d}" for i in range(1, 31)),  # at e24b04c (played), c9d07d9 (real)
    20: tuple(f"sg{i:02d}" for i in range(1, 31)),  # at 5caa88b (played), 2daa23e (real)
    21: tuple(f"sf{i:02d}" for i in range(1, 31)),  # at 3b3e068 (played), 76f02cc (real)
    22: tuple(f"se{i:02d}" for i in range(1, 31)),  # at b05db6a (played), d72cf9c (real)
    23: tuple(f"sd{i:02d}" for i in range(1, 31)),  # at 54864a7 (played), 510ed44 (real)
    24: tuple(f"sb{i:02d}" for i in range(1, 31)),  # 26254d5 (1040 played), 539a6a7 (real)
    25: tuple(f"sa{i:02d}" for i in range(1, 31)),  # 828c678 (3900 played), 7e48fc6 (real)
    26: tuple(f"ta{i:02d}" for i in range(1, 31)),  # 9f2fac0 (1040 played), 9af11d9 (real)
    27: tuple(f"tb{i:02d}" for i in range(1, 31)),  # "sc" is the development population
}
SEALED_ROUND = 27  # the round the next sealed run draws
POPULATIONS = {
    "dev": tuple(f"sc{i:02d}" for i in range(1, 31)),
    "spent": tuple(s for r in range(1, SEALED_ROUND) for s in SEALED_ROUNDS[r]),
    "sealed": SEALED_ROUNDS[SEALED_ROUND],
    # A spent round on its own replays its sealed run's plan: the same runs on the same
    # robots (development data now; the decisions' timing is live, so not every outcome).
    **{f"round{r}": SEALED_ROUNDS[r] for r in range(1, SEALED_ROUND)},
}
DEVELOPMENT = tuple(p for p in POPULATIONS if p != "sealed")
SERVICES = ("torque_classifier", "fusion")


def plan(runs: int, population: str, names: tuple[str, ...] = NAMES) -> list[Scenario]:
    """``runs`` scenarios: ``names`` in turn, each by the population's next subject."""
    subjects = POPULATIONS[population]
    return [
        plan_scenario(names[k % len(names)], subjects[k % len(subjects)], k // len(names))
        for k in range(runs)
    ]


def _wait_up(session: zenoh.Session, robots: list[str], timeout_s: float) -> list[str]:
    """The (robot, service) pairs still not answering their status after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    missing = [f"{r}/{s}" for r in robots for s in SERVICES]
    while time.monotonic() < deadline and missing:
        still = []
        for name in missing:
            robot, service = name.split("/")
            replies = session.get(keys.status_key(robot, service), timeout=2.0)
            if not any(reply.ok is not None for reply in replies):
                still.append(name)
        missing = still
        if missing:
            time.sleep(0.5)
    return missing


def simulate(
    scenarios: list[Scenario], robots: list[str], workers: int, wrist_sensor: bool = False
) -> list[RobotPlay]:
    """The robots' runs, scenario k to robot k mod N, their joint states (and wrist sensor
    readings) simulated in parallel."""
    shares = [scenarios[i :: len(robots)] for i in range(len(robots))]
    jobs = [(share, 7919 * (i + 1), wrist_sensor) for i, share in enumerate(shares)]
    if workers > 1:
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            states = pool.map(_simulate_job, jobs)
    else:
        states = [_simulate_job(job) for job in jobs]
    return [
        RobotPlay(robot, [Run(robot, s, t) for s, t in zip(share, series, strict=True)])
        for robot, share, series in zip(robots, shares, states, strict=True)
    ]


def commit() -> str:
    import subprocess

    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+changes" if dirty else "")


def run_suite(args: argparse.Namespace, scenarios: list[Scenario]) -> tuple[list[Any], dict]:
    if args.detector == "real":
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        runs = run_in_world(scenarios, args.policy, args.fusion_arg, endpoint)
        return runs, {"late_samples": None}
    robots = [f"sc{i:03d}" for i in range(1, args.robots + 1)]
    started = time.monotonic()
    plays = simulate(scenarios, robots, args.workers, args.wrist_sensor)
    log.info("simulated %d scenario runs in %.0f s", len(scenarios), time.monotonic() - started)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sensor = ["--push-guard-source", "wrench"] if args.wrist_sensor else []
    extra = {"fusion": ["--policy", args.policy, *sensor, *args.fusion_arg]}
    children = plan_children(
        ",".join(robots), endpoint, endpoint, services=list(SERVICES), extra=extra
    )
    supervisor = Supervisor(children, threading.Event())
    supervisor.start_all()
    try:
        with open_session(ZenohSettings(connect=[endpoint])) as session:
            player = Player(session, plays)
            missing = _wait_up(session, robots, args.startup_timeout)
            if missing:
                raise RuntimeError(f"not up after {args.startup_timeout:.0f} s: {missing[:5]}")
            time.sleep(1.0)  # fusion sees the played services' liveliness tokens
            log.info("playing %d runs on %d robots", len(scenarios), len(robots))
            player.run(threading.Event())
            time.sleep(0.5)
            player.close()
            runs = player.runs()
            meta = {"late_samples": player.late_samples}
    finally:
        supervisor.stop_all()
    return runs, meta


def main(argv: list[str] | None = None) -> int:
    return run_population(argv, None)


def run_population(argv: list[str] | None, population: str | None) -> int:
    """The command line; ``population`` is given only by bench/bench_scenarios.py (the
    sealed one runs only through it, on a committed tree)."""
    parser = argparse.ArgumentParser(
        prog="handover scenarios",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--runs", type=int, default=520, help="scenario runs (40 of each)")
    if population is None:
        parser.add_argument(
            "--population",
            choices=DEVELOPMENT,
            default="dev",
            help="dev (sc01–sc30), spent (every spent sealed round's subjects) or roundN "
            "(spent sealed round N's, its plan replayed); the sealed round runs only through "
            "bench/bench_scenarios.py",
        )
    parser.add_argument(
        "--detector",
        choices=("played", "real"),
        default="played",
        help="played: sees a wrapped hand throughout; real: the world's frames, the detector",
    )
    parser.add_argument("--robots", type=int, default=16, help="robots played at once")
    parser.add_argument("--policy", choices=list(POLICIES), default="fusion")
    parser.add_argument("--scenarios", help=f"comma separated subset of: {', '.join(NAMES)}")
    parser.add_argument(
        "--fusion-arg",
        action="append",
        default=[],
        metavar="ARG",
        help="passed on to fusion, e.g. --fusion-arg=--push-guard-pull-n=1",
    )
    parser.add_argument(
        "--wrist-sensor",
        action="store_true",
        help="played detector: the arm has a wrist F/T sensor too (the world's, published as "
        "the bridge does), and fusion's push guard reads it (--push-guard-source wrench)",
    )
    parser.add_argument("--workers", type=int, default=2, help="processes simulating torques")
    parser.add_argument("--startup-timeout", type=float, default=60.0)
    parser.add_argument("--out", type=Path, default=Path("build/scenarios"))
    add_logging_arguments(parser)
    args = parser.parse_args(argv)
    if population is not None:
        args.population = population
    setup_logging(args.log_format, args.log_level)
    names = tuple(args.scenarios.split(",")) if args.scenarios else NAMES
    unknown = [n for n in names if n not in CATALOGUE]
    if unknown:
        parser.error(f"unknown scenarios {unknown}; known: {', '.join(NAMES)}")
    if args.runs < 1 or args.robots < 1:
        parser.error("--runs and --robots must be positive")
    if args.wrist_sensor and args.detector == "real":
        parser.error("--wrist-sensor plays the arm: it needs --detector played")
    return execute(args, plan(args.runs, args.population, names))


def execute(args: argparse.Namespace, scenarios: list[Scenario]) -> int:
    try:
        runs, meta = run_suite(args, scenarios)
    except RuntimeError as error:
        log.error("%s", error)
        return 1
    meta.update(
        population=args.population,
        subjects=f"{POPULATIONS[args.population][0]}–{POPULATIONS[args.population][-1]}",
        policy=args.policy,
        robots=1 if args.detector == "real" else args.robots,
        fusion_args=args.fusion_arg,
        wrist_sensor=args.wrist_sensor,
        detector=args.detector,
        commit=commit(),
    )
    summary = summarise(runs, meta)
    write(runs, summary, args.out)
    print(report(summary))
    log.info("report in %s", args.out / "REPORT.md")
    return 0
