"""Scale: how many robots one torque_classifier, and one fusion, serve on this machine.

``--part classifier``: a router, one ``torque_classifier`` and one ``fusion`` serving N
robots, the fleet (``bench/fleet.py``) playing their arms at 40 Hz, grippers and detectors,
continuous trials of all six actions. Per N: the decision overhead (a release decision's
arrival − the newest evidence stamp it names: classification, transport and fusion), the
same counted from when that evidence was sent (``added_ms``: the fleet's detector sends a
frame 20 ms after its stamp, and a decision that waits for the frame it pairs with, since
no frame within fusion's slop had come yet, waits on the detector, not on the pipeline;
the overhead counts that wait, ``added_ms`` does not), the receiving acts missed, the
false releases, and each process's share of a core (``cores``: where the machine's two
go). Target (issue 8): ≥ 50 robots with the overhead p99 ≤ 10 ms.

``--spread``: when the robots' receivers act. ``herd`` (the default, and every figure
before 2026-12-21): the first trials begin over half a second, and since trials differ
little in length, every receiver acts within about 2 s of the others, every 4.5 s,
and between those moments nothing happens; ``apart``: the first trials begin over a
trial's cycle, so that the receivers act at independent moments, as those of robots in
separate cells would. The herd is the worst case for a service of many robots (100
receivers' windows at once); ``apart`` is the steady load.

``--part fusion``: the same without the classifier; the fleet also plays it (an early
estimate 250 ms after each true onset, a full one at 1 s), so that fusion alone carries N
robots. Target: ≥ 100 robots.

Everything, the fleet included, shares this machine's cores: the figures are for the
whole pipeline on them. ``host``: what the machine did to latency during the step, so that
a tail can be told the host's or ours: the share of its CPU time that the hypervisor gave to
others (``steal``, and in the worst second), and how late a process doing nothing but sleep
1 ms woke (``wake_late_ms_p99``, ``_max``; ``bench/_harness.py``, ``HostMeter``), and how
fast the machine ran fixed work just before the step (``speed_us``, ``speed_reference_us``:
the same code ran twice as fast on one boot as on another, so a figure is read beside it).

``--segments``: an observer process beside the pipeline (``bench/segments.py``) also
splits each release into the classifier's share, the estimate's way to fusion and
fusion's share, stamped by a process that does nothing else. ``--classifier-processes K``:
the classifier part with K classifiers, each serving every K-th robot, to see what sharding
the robots over processes gives on this machine's cores.

``--baseline DIR`` runs every step twice, in turn: the services from the checkout in DIR
(``git worktree add DIR <commit>``), then from this one, the fleet the same, so that a
change is measured side by side with the code before it, on the same machine in one run.

Run: .venv/bin/python -m bench.bench_scale [--part classifier|fusion|both]
     [--robots 10,25,50] [--seconds 60] [--baseline DIR] [--spread herd|apart]
     [--segments] [--classifier-processes K]
"""

import argparse
import json
import os
import re
import signal
import socket
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

from bench._harness import HostMeter, free_port, handover, percentile, result, speed_reference_us
from bench.fleet import (
    FUSION_FLAGS,
    GAP_S,
    RECEIVE,
    Fleet,
    Trial,
    cpu_s,
    rss_mb,
    simulate_acts,
)
from bench.segments import Observer
from common import keys
from common.session import ZenohSettings, open_session


def _status(session, robot: str, service: str) -> dict[str, Any] | None:
    for reply in session.get(keys.status_key(robot, service), timeout=3.0):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
    return None


def missed_why(trials: list[Trial], top: int = 5) -> dict[str, int]:
    """The receiving trials missed, by the last reason fusion gave to keep (its figures
    blanked, so that one rule's keeps count as one): what a miss at scale was refused for."""
    why: Counter[str] = Counter()
    for trial in trials:
        if trial.act.action in RECEIVE and not trial.released:
            last = trial.keeps[-1] if trial.keeps else "no decision at all"
            why[re.sub(r"\d+(\.\d+)?", "#", last)] += 1
    return dict(why.most_common(top))


def run_step(
    part: str,
    robots: int,
    seconds: float,
    pool,
    out: Path,
    tree: Path | None = None,
    tick_s: float = 0.005,
    spread: str = "herd",
    observe: bool = False,
    classifiers: int = 1,
) -> dict[str, Any]:
    names = [f"r{i:03d}" for i in range(1, robots + 1)]
    speed_us = speed_reference_us()  # before any service runs: the machine's own speed now
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    tag = f"{robots}-{'baseline' if tree else 'current'}"
    procs = {"router": handover("router", "--listen", endpoint, log=out / f"router-{tag}.log")}
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        with socket.socket() as sock:
            if sock.connect_ex(("127.0.0.1", port)) == 0:
                break
        time.sleep(0.05)
    observer = Observer(endpoint, out / f"segments-{tag}.json") if observe else None
    if observer is not None:
        observer.start()
    services = ["fusion"] if part == "fusion" else ["torque_classifier", "fusion"]
    for service in services:
        extra = list(FUSION_FLAGS) if service == "fusion" else []
        shards = classifiers if service == "torque_classifier" else 1
        for shard in range(shards):
            name = service if shards == 1 else f"{service}{shard}"
            procs[name] = handover(
                service, "--robot", ",".join(names[shard::shards]), "--connect", endpoint,
                *extra, log=out / f"{name}-{tag}.log", tree=tree,
            )  # fmt: skip
    session = open_session(ZenohSettings(connect=[endpoint]))
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            # each classifier's first robot: names[k] is the k-th classifier's
            if all(_status(session, n, s) for s in services for n in names[:classifiers]):
                break
            time.sleep(0.5)
        fleet = Fleet(session, names, pool, classify=part == "fusion", tick_s=tick_s)
        cpu_before = {name: cpu_s(proc.pid) for name, proc in procs.items()}
        cpu_before["fleet"] = cpu_s(os.getpid())
        started = time.monotonic()
        with HostMeter(seconds, speed_us=speed_us) as host:
            fleet.run(seconds, fleet.cycle_s() if spread == "apart" else GAP_S)
        elapsed = time.monotonic() - started
        cpu_after = {name: cpu_s(proc.pid) for name, proc in procs.items()}
        cpu_after["fleet"] = cpu_s(os.getpid())
        time.sleep(1.0)
        statuses = {s: _status(session, names[0], s) or {} for s in services}
        memory = {name: rss_mb(proc.pid) for name, proc in procs.items()}
        fleet.close()
    finally:
        session.close()
        for proc in procs.values():
            proc.send_signal(signal.SIGTERM)
        for proc in procs.values():
            proc.wait(60)
        if observer is not None:
            observer.stop()
    trials = fleet.trials()
    overheads = [t.release_overhead_ms for t in trials if t.release_overhead_ms is not None]
    added = [t.release_added_ms for t in trials if t.release_added_ms is not None]
    return {
        "robots": robots,
        "tick_ms": tick_s * 1e3,
        "spread": spread,
        "classifiers": classifiers if part == "classifier" else 0,
        "trials": len(trials),
        "receiving": sum(t.act.action in RECEIVE for t in trials),
        "missed": sum(t.act.action in RECEIVE and not t.released for t in trials),
        "false_releases": sum(t.act.action not in RECEIVE and t.released for t in trials),
        "missed_why": missed_why(trials),
        "overhead_ms_p50": round(percentile(overheads, 50), 2) if overheads else None,
        "overhead_ms_p99": round(percentile(overheads, 99), 2) if overheads else None,
        "added_ms_p50": round(percentile(added, 50), 2) if added else None,
        "added_ms_p99": round(percentile(added, 99), 2) if added else None,
        "fusion_processing_ms_p99": statuses["fusion"].get("processing_ms_p99"),
        # the first classifier's, with --classifier-processes (it answers for names[0])
        "classifier_inference_ms_p99": statuses.get("torque_classifier", {}).get(
            "inference_ms_p99"
        ),
        "fleet_late_ticks": fleet.late_ticks,
        "segments": observer.summary() if observer is not None else None,
        # What the machine did to latency: CPU time its hypervisor took, a bare wake-up's lateness.
        "host": host.summary(),
        "rss_mb": {k: round(v, 1) for k, v in memory.items() if v is not None},
        # Each process's share of one core while the fleet ran (the fleet is this one).
        "cores": {
            name: round((after - before) / elapsed, 3)
            for name, before in cpu_before.items()
            if before is not None and (after := cpu_after[name]) is not None
        },
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--part", choices=("classifier", "fusion", "both"), default="both")
    parser.add_argument("--robots", help="comma separated (default 10,25,50 | 25,50,100)")
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--baseline", type=Path, help="a checkout whose services run first")
    parser.add_argument(
        "--tick-ms",
        type=float,
        default=5.0,
        help="the fleet's tick: each robot's samples go out at the first tick after they "
        "are due, so all robots' samples of a tick go out together (default 5)",
    )
    parser.add_argument(
        "--spread",
        choices=("herd", "apart"),
        default="herd",
        help="herd (default): every robot's receiver acts within half a second of the "
        "others', trial after trial; apart: the robots' first trials spread over a "
        "trial's cycle, so that they act at independent moments",
    )
    parser.add_argument(
        "--segments",
        action="store_true",
        help="an observer process splits each release into the classifier's, the way's "
        "and fusion's shares (bench/segments.py)",
    )
    parser.add_argument(
        "--classifier-processes",
        type=int,
        default=1,
        metavar="K",
        help="the classifier part with K classifiers, each serving every K-th robot",
    )
    args = parser.parse_args()
    if args.classifier_processes < 1:
        parser.error("--classifier-processes must be at least 1")
    out = Path(tempfile.mkdtemp(prefix="bench-scale-"))
    print("simulating 36 acts …", flush=True)
    pool = simulate_acts(36)
    parts = ("classifier", "fusion") if args.part == "both" else (args.part,)
    for part in parts:
        default = "10,25,50" if part == "classifier" else "25,50,100"
        for robots in [int(n) for n in (args.robots or default).split(",")]:
            trees = [args.baseline, None] if args.baseline else [None]
            for tree in trees:
                step = run_step(
                    part, robots, args.seconds, pool, out, tree, args.tick_ms / 1e3, args.spread,
                    args.segments, args.classifier_processes,
                )  # fmt: skip
                print(json.dumps(step), flush=True)
                _result(part, robots, step, "baseline" if tree else "current")
    print(f"logs: {out}")
    return 0


def _result(part: str, robots: int, step: dict[str, Any], code: str) -> None:
    result(
        bench=f"scale_{part}",
        code=code,
        robots=robots,
        tick_ms=step["tick_ms"],
        spread=step["spread"],
        trials=step["trials"],
        missed=step["missed"],
        false_releases=step["false_releases"],
        overhead_ms_p50=step["overhead_ms_p50"],
        overhead_ms_p99=step["overhead_ms_p99"],
        added_ms_p50=step["added_ms_p50"],
        added_ms_p99=step["added_ms_p99"],
        fleet_late_ticks=step["fleet_late_ticks"],
        classifiers=step["classifiers"],
        **{f"host_{name}": value for name, value in step["host"].items()},
        **{f"segment_{name}": value for name, value in (step["segments"] or {}).items()},
    )


if __name__ == "__main__":
    raise SystemExit(main())
