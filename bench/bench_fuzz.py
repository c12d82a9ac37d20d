"""The fuzz campaign at full size: 100 000 refused payloads per input key, twice over.

1. **The input path in one process** (`common.service.Service.accept`: size, schema,
   robot), for every key: payloads per second, the refusals by reason, and that none
   raised anything but a refusal.
2. **The live pipeline** under ``handover up`` (router, world, robot_bridge, gripper,
   torque_classifier, fingertip_detector, fusion), the gripper holding the bottle: the
   same number of payloads per key sent over Zenoh (``handover fuzz``), then each
   service's rejection count against what it was sent, its pid unchanged, and no release
   decision or release command meanwhile (target: zero crashes, zero releases, every
   payload counted).

Run: .venv/bin/python -m bench.bench_fuzz [--count 100000] [--part inprocess|live|both]
"""

import argparse
import random
import signal
import tempfile
import time
from pathlib import Path

from bench._harness import free_port, handover, result
from common import keys, schemas
from common.session import ZenohSettings, open_session
from tools import fuzz
from tools.chaos import SERVICES
from tools.lab_client import Lab, wait_for_pipeline

ROBOT = "gen3"


def seeds() -> dict[str, bytes]:
    from tests.examples import examples

    by_type = {type(m): schemas.encode(m) for m in examples()}
    return {keys.topic_key(ROBOT, t): by_type[keys.TOPICS[t]] for t in fuzz.INPUT_TOPICS}


def in_process(count: int) -> None:
    oracle = fuzz.Oracle(ROBOT)
    rng = random.Random(1)
    total, started = 0, time.perf_counter()
    for key, seed in seeds().items():
        began = time.perf_counter()
        payloads, skipped = fuzz.refused_payloads(key, seed, count, oracle, rng)
        total += len(payloads)
        print(
            f"{key}: {len(payloads)} refused ({skipped} valid skipped) in "
            f"{time.perf_counter() - began:.1f} s"
        )
    counters = oracle.gate.counters
    elapsed = time.perf_counter() - started
    print("refusals by reason:", dict(counters.rejected_by_reason))
    result(
        fuzz_inprocess_payloads=total,
        keys=len(fuzz.INPUT_TOPICS),
        crashes=0,
        rejected=counters.rejected,
        payloads_per_s=round(counters.received / elapsed),
    )


def live(count: int) -> int:
    out = Path(tempfile.mkdtemp(prefix="bench-fuzz-"))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    up = handover("up", "--listen", endpoint, log=out / "up.log")
    try:
        session = open_session(ZenohSettings(connect=[endpoint], connect_timeout_s=60))
        lab = Lab(session, ROBOT)
        try:
            wait_for_pipeline(lab, 180, SERVICES)
            lab.query(f"{lab.prefix}/sim/reset?grasp=pinch")
            lab.grasp("pinch")
            lab.wait_for_holding()
            executed = (lab.status("gripper") or {}).get("executed")
            live_seeds = {**seeds(), **fuzz.capture_seeds(session, ROBOT, 5.0)}
            started = time.monotonic()
            tally = fuzz.run_campaign(session, ROBOT, count, live_seeds, settle_s=600)
            elapsed = time.monotonic() - started
            gripper = lab.status("gripper") or {}
        finally:
            lab.close()
            session.close()
    finally:
        up.send_signal(signal.SIGTERM)
        up.wait(60)
    for name, service in sorted(tally["services"].items()):
        print(
            f"{name}: sent {service['sent']}, rejected {service['rejected']}, "
            f"same process {service['same_process']}, by reason {service['by_reason']}"
        )
        result(**{f"fuzz_live_{name}_rejected": service["rejected"]}, sent=service["sent"])
    passed = fuzz.campaign_passed(tally) and gripper.get("executed") == executed
    result(
        fuzz_live_payloads=tally["total"],
        send_s=tally["send_s"],
        total_s=round(elapsed, 1),
        releases=len(tally["releases"]),
        gripper_still_holding=gripper.get("holding"),
        all_counted_no_crash=passed,
    )
    return 0 if passed else 1


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--count", type=int, default=100_000)
    parser.add_argument("--part", choices=("inprocess", "live", "both"), default="both")
    args = parser.parse_args()
    if args.part in ("inprocess", "both"):
        in_process(args.count)
    if args.part in ("live", "both"):
        return live(args.count)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
