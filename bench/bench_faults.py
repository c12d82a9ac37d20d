"""Fault injection at length: every process killed mid-act, several rounds, under ``handover up``.

Each round kills each of robot_bridge, torque_classifier, fingertip_detector, fusion,
gripper, the recorder and the router (SIGKILL) at a random moment of a study trial's act,
the acts alternating between keeping ones (no-action, bump, push) and receiving ones
(hold, pull, pull-up); see ``tools/chaos.py``. Targets (issue 8): no false release and no
drop in any faulted trial; each victim back within 5 s (the router: every service
answering through it again); the next trial released and taken.

Run: .venv/bin/python -m bench.bench_faults [--rounds 4]
"""

import argparse
import signal
import tempfile
from pathlib import Path

from bench._harness import free_port, handover
from tools import chaos


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    out = Path(tempfile.mkdtemp(prefix="bench-faults-"))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    up = handover(
        "up",
        "--listen",
        endpoint,
        "--record",
        str(out / "recordings"),
        "--record-key",
        "handover/gen3/decision",
        "--record-key",
        "handover/gen3/gripper/**",
        log=out / "up.log",
    )
    try:
        faults = chaos.run(
            endpoint, "gen3", list(chaos.VICTIMS_ALL), args.rounds, out / "trials", args.seed
        )
    finally:
        up.send_signal(signal.SIGTERM)
        up.wait(60)
    for line in chaos.summary_lines(faults):
        print(line)
    recoveries = [f.recovered_s for f in faults if f.recovered_s is not None]
    print(
        f"RESULT chaos_recovery_s_max={max(recoveries)} within_5_s="
        f"{sum(r <= 5 for r in recoveries)}/{len(faults)} (logs: {out})"
    )
    return 0 if all(f.ok for f in faults) else 1


if __name__ == "__main__":
    raise SystemExit(main())
