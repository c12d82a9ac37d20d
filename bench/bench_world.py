"""The simulated lab's real-time factor with the camera on, and batch generation speed.

World: ``handover world --free-run`` (not paced to the clock) pinned to one core, with its
1 kHz arm feedback and 30 fps colour + depth at --camera; the real-time factor is simulated
time over wall time, read from its status after --duration s. Target: ≥ 1.0 at ≥ 424×240.
Batch: ``handover collect --batch`` for --batch-trials per action and subject over the 10
dataset subjects on 2 workers, extrapolated to LAB.md §6's 6000 trials (target ≤ 15 min);
``--batch-trials 100`` generates the whole set.

Run: .venv/bin/python -m bench.bench_world [--camera 424x240] [--batch-trials 5]
"""

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time

from bench._harness import ROOT, handover, result, router
from common.session import ZenohSettings, open_session


def world_rtf(camera: str, duration: float) -> float:
    with router() as endpoint:
        proc = handover("world", "--connect", endpoint, "--free-run", "--camera", camera)
        os.sched_setaffinity(proc.pid, {0})
        session = open_session(ZenohSettings(connect=[endpoint]))
        time.sleep(duration)
        status = {}
        for reply in session.get("handover/gen3/status/world", timeout=5):
            if reply.ok is not None:
                status = json.loads(reply.ok.payload.to_bytes())
        session.close()
        proc.terminate()
        proc.wait(20)
    return float(status["real_time_factor"])


def batch(trials: int) -> tuple[int, float]:
    out = tempfile.mkdtemp(prefix="bench-batch-")
    started = time.monotonic()
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "tools.cli",
            "collect",
            "--batch",
            "--trials",
            str(trials),
            "--workers",
            "2",
            "-o",
            out,
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    )
    elapsed = time.monotonic() - started
    count = int(re.search(r"(\d+) trials in", run.stdout)[1])
    return count, elapsed


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--camera", default="424x240")
    parser.add_argument("--duration", type=float, default=15.0)
    parser.add_argument("--batch-trials", type=int, default=5)
    args = parser.parse_args()
    rtf = world_rtf(args.camera, args.duration)
    print(f"world, one core, camera {args.camera} at 30 fps + 1 kHz feedback: RTF {rtf:.2f}")
    count, elapsed = batch(args.batch_trials)
    minutes_6000 = elapsed / count * 6000 / 60
    print(
        f"batch: {count} trials in {elapsed:.1f} s on 2 workers → 6000 trials in "
        f"{minutes_6000:.1f} min"
    )
    result(
        world_rtf=round(rtf, 2),
        camera=args.camera,
        batch_trials=count,
        batch_s=round(elapsed, 1),
        minutes_for_6000=round(minutes_6000, 1),
    )


if __name__ == "__main__":
    main()
