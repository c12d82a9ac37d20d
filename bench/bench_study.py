"""The study's targets (issue 6) from ``handover experiment`` on the 30 held-out subjects.

Runs the experiment (every process separate, as in production), then prints one RESULT
line per policy: success over its trials, false releases on no-action, bump and push, and
the release latency from the true onset (median). Targets: fusion ≥ 99.5 % success, no
false release at all, latency median ≤ 300 ms.

Run: .venv/bin/python -m bench.bench_study [--part a] [--subjects 30] [--policies fusion]
(30 subjects × 6 actions take about 9.5 minutes per policy on 2 cores.)
"""

import argparse
import csv
import signal
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from bench._harness import ROOT, free_port, result


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--part", choices=("a", "b"), default="a")
    parser.add_argument("--subjects", type=int, default=30)
    parser.add_argument("--policies", default=None)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="bench-study-"))
    command = [
        sys.executable,
        "-m",
        "tools.cli",
        "experiment",
        "--part",
        args.part,
        "--subjects",
        str(args.subjects),
        "--out",
        str(out),
        "--log-level",
        "warning",
        "--listen",
        f"tcp/127.0.0.1:{free_port()}",
    ]
    if args.policies:
        command += ["--policies", args.policies]
    experiment = subprocess.Popen(command, cwd=ROOT)
    # SIGTERM here reaches the experiment too, which stops its services and keeps its report.
    signal.signal(signal.SIGTERM, lambda *_: experiment.send_signal(signal.SIGTERM))
    if experiment.wait() != 0:
        raise SystemExit(f"handover experiment exited with {experiment.returncode}")
    with open(out / "trials.csv") as file:
        rows = list(csv.DictReader(file))
    for policy in dict.fromkeys(r["policy"] for r in rows):
        mine = [r for r in rows if r["policy"] == policy]
        wins = sum(r["success"] == "True" for r in mine)
        false = sum(
            r["released"] == "True" for r in mine if r["action"] in ("no-action", "bump", "push")
        )
        latencies = [float(r["latency_ms"]) for r in mine if r["latency_ms"]]
        result(
            bench=f"study_part_{args.part}",
            policy=policy,
            trials=len(mine),
            success=wins,
            success_rate=round(wins / len(mine), 4),
            false_releases=false,
            latency_ms_median=round(statistics.median(latencies), 1) if latencies else "-",
            report=out / "report.md",
        )


if __name__ == "__main__":
    main()
