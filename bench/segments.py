"""Where a release decision's time goes: an observer process beside the pipeline.

The fleet that plays the robots stamps each decision's arrival itself, and a decision that
comes while the fleet's own Python holds the GIL waits for it. An observer that does
nothing else subscribes to every robot's action estimates and release decisions and
stamps each as it comes; :func:`segments` then splits each release that an estimate set
off (the classifier part's releases) into:

- ``classify_ms``: the estimate's publication (its window's end plus the ``latency_ms``
  the classifier reports) − the decision's newest evidence stamp: the joint states' way to
  the classifier, their wait in its drain, the stream and the network, less however much
  newer than the window's end fusion's newest evidence is;
- ``to_fusion_ms``: the observer's arrival of the estimate − its publication: the way
  through the router, which fusion's subscription takes as well;
- ``fusion_ms``: the observer's arrival of the decision − that of its estimate: fusion's
  drain, its logic, and the decision's way back through the router;
- ``overhead_ms``: the observer's arrival of the decision − its newest evidence stamp (the
  scale bench's overhead, stamped by a process that is never busy), the sum of the three.

Run by ``bench/bench_scale.py --segments``; alone: ``python -m bench.segments ENDPOINT
OUT.json`` records until SIGTERM, then writes the rows.
"""

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from bench._harness import ROOT, percentile
from common import schemas
from common.session import ZenohSettings, close_session, open_session

SEGMENTS = ("classify_ms", "to_fusion_ms", "fusion_ms", "overhead_ms")


def observe(endpoint: str, out: Path, stop: threading.Event) -> int:
    """Record each estimate and release decision's arrival until ``stop``, then write them."""
    session = open_session(ZenohSettings(connect=[endpoint]))
    estimates: list[dict[str, Any]] = []
    releases: list[dict[str, Any]] = []
    lock = threading.Lock()

    def on_estimate(sample: zenoh.Sample) -> None:
        arrived = time.time_ns()
        estimate = schemas.decode(sample.payload.to_bytes(), schemas.ActionEstimate)
        row = {
            "robot": estimate.robot,
            "stamp_ns": estimate.stamp_ns,
            "published_ns": estimate.window_end_ns + round(estimate.latency_ms * 1e6),
            "arrived_ns": arrived,
        }
        with lock:
            estimates.append(row)

    def on_decision(sample: zenoh.Sample) -> None:
        arrived = time.time_ns()
        decision = schemas.decode(sample.payload.to_bytes(), schemas.ReleaseDecision)
        if not decision.release:
            return
        row = {
            "robot": decision.robot,
            "trigger": decision.trigger,
            "evidence_stamps": dict(decision.evidence_stamps),
            "arrived_ns": arrived,
        }
        with lock:
            releases.append(row)

    subscribers = [
        session.declare_subscriber("handover/*/action", on_estimate),
        session.declare_subscriber("handover/*/decision", on_decision),
    ]
    _ready(out).touch()
    stop.wait()
    for subscriber in subscribers:
        subscriber.undeclare()
    close_session(session)
    with lock:
        out.write_text(json.dumps({"estimates": estimates, "releases": releases}))
    return 0


def segments(rows: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """Each segment's p50, p90 and p99 over the releases an estimate set off."""
    published = {(e["robot"], e["stamp_ns"]): e for e in rows["estimates"]}
    values: dict[str, list[float]] = {name: [] for name in SEGMENTS}
    unmatched = 0
    for release in rows["releases"]:
        stamps = {k: s for k, s in release["evidence_stamps"].items() if k != "gripper/state"}
        estimate = published.get((release["robot"], stamps.get("action")))
        if release["trigger"] != "action" or estimate is None:
            unmatched += 1
            continue
        newest = max(stamps.values())
        values["classify_ms"].append((estimate["published_ns"] - newest) / 1e6)
        values["to_fusion_ms"].append((estimate["arrived_ns"] - estimate["published_ns"]) / 1e6)
        values["fusion_ms"].append((release["arrived_ns"] - estimate["arrived_ns"]) / 1e6)
        values["overhead_ms"].append((release["arrived_ns"] - newest) / 1e6)
    summary: dict[str, Any] = {"releases": len(values["overhead_ms"]), "unmatched": unmatched}
    for name, series in values.items():
        for q in (50, 90, 99):
            summary[f"{name}_p{q}"] = round(percentile(series, q), 2) if series else None
    return summary


def _ready(out: Path) -> Path:
    return out.with_suffix(".ready")


class Observer:
    """The observer as a process of its own, for the span of a ``with`` block."""

    def __init__(self, endpoint: str, out: Path) -> None:
        self.endpoint, self.out = endpoint, out
        self.proc: subprocess.Popen[bytes] | None = None

    def __enter__(self) -> "Observer":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "bench.segments", self.endpoint, str(self.out)], cwd=ROOT
        )
        deadline = time.monotonic() + 30
        while not _ready(self.out).exists():  # subscribed: nothing it should see is missed
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.proc.kill()
                raise RuntimeError("the observer did not come up")
            time.sleep(0.05)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            self.proc.wait(30)

    def summary(self) -> dict[str, Any]:
        if self.proc is None or self.proc.returncode != 0 or not self.out.is_file():
            raise RuntimeError(f"the observer did not write {self.out}")
        return segments(json.loads(self.out.read_text()))


def main(argv: list[str] | None = None) -> int:
    endpoint, out = argv or sys.argv[1:]
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    return observe(endpoint, Path(out), stop)


if __name__ == "__main__":
    raise SystemExit(main())
