"""Publish → subscribe latency through a router on loopback, joint states at 1 kHz.

A loadgen process publishes JointState at --rate; this process subscribes through the
router and takes latency = arrival time − the payload's stamp_ns (one clock: same host).
Target (issue 2): p99 ≤ 2 ms at 1 kHz.

Run: .venv/bin/python -m bench.bench_latency [--rate 1000] [--duration 10]
"""

import argparse
import threading
import time

import zenoh

from bench._harness import handover, percentile, result, router
from common import schemas
from common.session import ZenohSettings, open_session


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--rate", type=float, default=1000)
    parser.add_argument("--duration", type=float, default=10)
    args = parser.parse_args()
    latencies_ms: list[float] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        arrived = time.time_ns()
        stamp = schemas.decode_header(sample.payload.to_bytes()).stamp_ns
        with lock:
            latencies_ms.append((arrived - stamp) / 1e6)

    with router() as endpoint:
        session = open_session(ZenohSettings(connect=[endpoint]))
        subscriber = session.declare_subscriber("handover/bench/joint_states", on_sample)
        time.sleep(0.5)
        gen = handover(
            "loadgen",
            "--robot",
            "bench",
            "--connect",
            endpoint,
            "--camera-rate",
            "0",
            "--joint-rate",
            str(args.rate),
            "--duration",
            str(args.duration + 1),
        )
        gen.wait(args.duration + 60)
        subscriber.undeclare()
        session.close()
    steady = latencies_ms[int(args.rate) :]  # the first second includes connection set-up
    p50, p99, worst = (percentile(steady, 50), percentile(steady, 99), max(steady))
    print(
        f"{len(steady)} samples at {args.rate:.0f} Hz: p50 {p50:.3f} ms, p99 {p99:.3f} ms, "
        f"max {worst:.3f} ms"
    )
    result(
        rate_hz=int(args.rate),
        samples=len(steady),
        p50_ms=round(p50, 3),
        p99_ms=round(p99, 3),
        max_ms=round(worst, 3),
    )


if __name__ == "__main__":
    main()
