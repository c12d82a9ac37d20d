"""Soak: continuous trials on a fleet of simulated robots, with recording on.

A router, one ``torque_classifier`` and one ``fusion --policy fusion`` serving every
robot, and a recorder writing ``handover/**`` to one MCAP file, each its own process; the
fleet (``bench/fleet.py``) plays the robots' arms, grippers and detectors. Every 10 s the
resident memory of each process and the recorder's counts are sampled. At the end the
recorder is stopped with SIGTERM and its files read back in full, CRCs checked (it goes on in
a new file every 5 minutes: an MCAP file's chunk index stays in memory until the file is
finished, about 3 kB a chunk here, which would otherwise grow with the recording).

Targets (issue 8): memory growth under 10 % after the warm-up, no decision missed (every
receiving act released, no other), no recorder drop, the MCAP file complete and valid.

Every act is drawn fresh (issue 18): the pool holds as many as the run's trials can use,
each its own subject and index, simulated before the run on two processes
(``acts_replayed`` says whether the pool ran out). The detector is still played from the
true act, so the soak's "no false release" holds by construction: it shows load, memory
and the recorder, not the safety of a decision (docs/safety.md; ``handover scenarios``
does that). CI's minute (tests/test_soak.py) replays a pool of 12 acts: it checks the
load, the memory and the recorder, and a fixed pool keeps its "nothing missed" exact.

``--detector real``: the soak in the simulated world instead (bench/soak_world.py): one
robot, the whole pipeline with the real detector on the world's rendered frames, the
adversarial scenarios played one after another, each drawn fresh, recording on; its false
releases are the detector's and the classifier's, not fixed by construction.

Run: .venv/bin/python -m bench.bench_soak [--robots 10] [--minutes 30] [--warmup-minutes 3]
     [--detector played|real]
"""

import argparse
import json
import signal
import socket
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from bench._harness import free_port, handover, memory_growth, percentile, result
from bench.fleet import FUSION_FLAGS, GAP_S, PRE_ROLL_S, RECEIVE, Fleet, rss_mb, simulate_acts
from common import keys
from common.mcap_io import read_recording
from common.session import ZenohSettings, open_session

SAMPLE_EVERY_S = 10.0


def _wait_listening(port: int, timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as sock:
            if sock.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise RuntimeError("router did not come up")


def _query(session, key: str) -> dict[str, Any] | None:
    for reply in session.get(key, timeout=3.0):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
    return None


# The shortest a fleet's trial can be: the gap, the still pre-roll, the earliest onset
# (1.0 s), the act's 1.2 s and the 0.3 s for late decisions.
TRIAL_S_MIN = GAP_S + PRE_ROLL_S + 1.0 + 1.2 + 0.3


def run_soak(
    robots: int,
    duration_s: float,
    warmup_s: float,
    out: Path,
    acts: int | None = None,
    split_minutes: float = 5.0,
    workers: int = 2,
) -> dict[str, Any]:
    """``acts``: the pool's size; by default enough that no act is played twice."""
    names = [f"r{i:02d}" for i in range(1, robots + 1)]
    if acts is None:
        acts = round(robots * (duration_s / TRIAL_S_MIN + 2))
    print(f"simulating {acts} acts …", flush=True)
    pool = simulate_acts(acts, workers=workers)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    recording = out / "soak.mcap"
    procs = {"router": handover("router", "--listen", endpoint, log=out / "router.log")}
    _wait_listening(port)
    robot_arg = ",".join(names)
    procs["torque_classifier"] = handover(
        "torque_classifier", "--robot", robot_arg, "--connect", endpoint,
        log=out / "torque_classifier.log",
    )  # fmt: skip
    procs["fusion"] = handover(
        "fusion", "--robot", robot_arg, "--connect", endpoint, *FUSION_FLAGS,
        log=out / "fusion.log",
    )  # fmt: skip
    procs["recorder"] = handover(
        "record", "-o", str(recording), "--connect", endpoint,
        "--split-minutes", str(split_minutes), log=out / "recorder.log",
    )  # fmt: skip
    session = open_session(ZenohSettings(connect=[endpoint]))
    memory: dict[str, list[tuple[float, float]]] = {name: [] for name in procs}
    recorder_samples: list[dict[str, Any]] = []
    stop = threading.Event()
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            up = [
                _query(session, keys.status_key(names[0], s))
                for s in ("torque_classifier", "fusion")
            ]
            if all(up) and _query(session, keys.RECORDER_STATUS):
                break
            time.sleep(0.5)
        fleet = Fleet(session, names, pool)
        began = time.monotonic()

        def sample() -> None:
            while not stop.wait(SAMPLE_EVERY_S):
                t = time.monotonic() - began
                for name, proc in procs.items():
                    value = rss_mb(proc.pid)
                    if value is not None:
                        memory[name].append((t, value))
                status = _query(session, keys.RECORDER_STATUS) or {}
                recorder_samples.append({"t": t, **status})

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        fleet.run(duration_s)
        stop.set()
        sampler.join()
        time.sleep(1.0)
        recorder_status = _query(session, keys.RECORDER_STATUS) or {}
        fusion_status = _query(session, keys.status_key(names[0], "fusion")) or {}
        fleet.close()
    finally:
        stop.set()
        session.close()
        for name in ("recorder", "fusion", "torque_classifier", "router"):
            procs[name].send_signal(signal.SIGTERM)
            procs[name].wait(60)
    trials = fleet.trials()
    missed = [t for t in trials if t.act.action in RECEIVE and not t.released]
    false = [t for t in trials if t.act.action not in RECEIVE and t.released]
    overheads = [t.release_overhead_ms for t in trials if t.release_overhead_ms is not None]
    parts = [recording, *sorted(out.glob("soak-*.mcap"))]
    # Every part complete: CRCs checked, the footer and summary required.
    read_back = sum(1 for part in parts for _ in read_recording(part))
    return {
        "robots": robots,
        "duration_s": round(duration_s),
        "trials": len(trials),
        "acts_simulated": len(pool),
        "acts_replayed": fleet.replayed,
        "missed": len(missed),
        "false_releases": len(false),
        "missed_examples": [(t.robot, t.act.action) for t in missed[:5]],
        "decisions": fleet.decisions,
        "fleet_late_ticks": fleet.late_ticks,
        "overhead_ms_p50": round(percentile(overheads, 50), 2) if overheads else None,
        "overhead_ms_p99": round(percentile(overheads, 99), 2) if overheads else None,
        "memory": memory_growth(memory, warmup_s),
        "recorder_dropped": recorder_status.get("dropped"),
        "recorded": recorder_status.get("recorded_total"),
        "mcap_files": len(parts),
        "mcap_messages": read_back,
        "mcap_bytes": sum(part.stat().st_size for part in parts),
        "fusion_rejected": fusion_status.get("rejected"),
        "recorder_samples": len(recorder_samples),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--robots", type=int, default=10)
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--warmup-minutes", type=float, default=3.0)
    parser.add_argument("--detector", choices=("played", "real"), default="played")
    args = parser.parse_args()
    out = Path(tempfile.mkdtemp(prefix="bench-soak-"))
    if args.detector == "real":
        return world_soak(args.minutes * 60, args.warmup_minutes * 60, out)
    report = run_soak(args.robots, args.minutes * 60, args.warmup_minutes * 60, out)
    print(json.dumps(report, indent=1, default=str))
    worst = max((m["growth_pct"] for m in report["memory"].values()), default=None)
    result(
        bench="soak",
        robots=report["robots"],
        minutes=round(report["duration_s"] / 60, 1),
        trials=report["trials"],
        missed=report["missed"],
        false_releases=report["false_releases"],
        memory_growth_pct_max=worst,
        recorder_dropped=report["recorder_dropped"],
        mcap_messages=report["mcap_messages"],
        mcap_mb=round(report["mcap_bytes"] / 1e6, 1),
        overhead_ms_p99=report["overhead_ms_p99"],
    )
    for name, figures in report["memory"].items():
        result(**{f"soak_rss_{name}_mb": figures["end_mb"]}, growth_pct=figures["growth_pct"])
    ok = (
        report["missed"] == 0
        and report["false_releases"] == 0
        and report["recorder_dropped"] == 0
        and worst is not None
        and worst < 10
    )
    print(f"logs and recording: {out}")
    return 0 if ok else 1


def world_soak(duration_s: float, warmup_s: float, out: Path) -> int:
    from bench.soak_world import run_world_soak

    report = run_world_soak(duration_s, warmup_s, out)
    print(json.dumps(report, indent=1, default=str))
    worst = max((m["growth_pct"] for m in report["memory"].values()), default=None)
    released = report["receiving_released"]
    result(
        bench="soak_world",
        detector="real",
        robots=1,
        minutes=round(duration_s / 60, 1),
        runs=report["runs"],
        false_releases=report["false_releases"],
        receiving_released=f"{released['count']}/{released['of']}",
        memory_growth_pct_max=worst,
        recorder_dropped=report["recorder_dropped"],
        mcap_messages=report["mcap_messages"],
        mcap_mb=round(report["mcap_bytes"] / 1e6, 1),
    )
    for name, figures in report["memory"].items():
        result(**{f"soak_world_rss_{name}_mb": figures["end_mb"]}, growth_pct=figures["growth_pct"])
    print(f"scenario report, logs and recording: {out}")
    ok = report["false_releases"] == 0 and report["recorder_dropped"] == 0
    return 0 if ok and worst is not None and worst < 10 else 1


if __name__ == "__main__":
    raise SystemExit(main())
