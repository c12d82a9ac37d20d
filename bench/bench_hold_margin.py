"""The hold check's margin: the force a touch and a gentle hold bear out, from the joint
torques and from a wrist F/T sensor, against the force the scenario applied.

Fusion's push guard weighs a hold estimate by the mean force over 250 ms since the act's
onset, at 0.45 N (services/fusion/push_guard.py): between the scenarios' touch (a grasp
let go, under 0.4 N) and LAB.md §5's gentlest hold (0.5 N). This simulates the development
population's touches (``grasp-let-go``), holds and holds after a bump (sim/scenarios.py) in
the lab, with the world's F/T sensor at the flange read as the bridge reads it
(tools/scenario_play.py, ``wrist_sensor``), and feeds each series to two push guards, one
per source, offline: no services, no timing. At 0.25 s and 1.0 s after the onset (an early
estimate's and a full window's) it prints, per scenario and source, the range of the
force borne out and its error against the applied force's mean over the same 250 ms.

Run: .venv/bin/python -m bench.bench_hold_margin [--runs 120] [--workers 2]
"""

import argparse
import multiprocessing
import sys
from dataclasses import replace

import numpy as np

from bench._harness import result
from services.fusion.config import FusionConfig
from services.fusion.push_guard import SOURCES, PushGuard
from sim.scenarios import Scenario
from tools.scenario_play import JOINT_PERIOD_S, PRE_S, simulate_joint_states
from tools.scenarios import plan

NAMES = ("grasp-let-go", "hold", "bump-hold")
AFTER_ONSET_S = (0.25, 1.0)
HOLD_SPAN_S = FusionConfig().push_guard_hold_span_ms / 1e3

# per scenario: {seconds after the onset: (applied, torques, wrench)} in N
Borne = dict[float, tuple[float, float, float]]


def _guards() -> dict[str, PushGuard]:
    """Fusion's own push guard (its defaults), one reading each source."""
    guards = {
        source: replace(FusionConfig(), push_guard_source=source).push_guard() for source in SOURCES
    }
    for guard in guards.values():
        guard.set_grasp("pinch")
    return guards


def borne(job: tuple[list[Scenario], int]) -> list[tuple[str, Borne]]:
    scenarios, seed = job
    out = []
    for scenario, series in zip(
        scenarios, simulate_joint_states(scenarios, seed, wrist_sensor=True), strict=True
    ):
        assert series.wrench is not None
        onset = scenario.receiving_onset_s
        if onset is None:  # a touch: its one part's onset
            onset = scenario.parts[-1].onset_s
        onset_ns = round((PRE_S + onset) * 1e9)
        guards = _guards()
        times = np.arange(len(series)) * JOINT_PERIOD_S
        figures: Borne = {}
        for k, t in enumerate(times):
            stamp = round(t * 1e9)
            for guard in guards.values():
                guard.push(stamp, series.position[k], series.effort[k])
                if not np.isnan(series.wrench[k, 0]):
                    guard.push_wrench(stamp, series.wrench[k])
            for after in AFTER_ONSET_S:
                if abs(t - (PRE_S + onset + after)) < JOINT_PERIOD_S / 2:
                    span = times[(times > t - HOLD_SPAN_S + 1e-9) & (times <= t + 1e-9)]
                    applied = np.mean([scenario.force(x - PRE_S) for x in span], axis=0)
                    force = [
                        guard.force_since(stamp, onset_ns, guard.hold_span_ns)
                        for guard in guards.values()
                    ]
                    norms = [float(np.linalg.norm(f)) if f is not None else np.nan for f in force]
                    figures[after] = (float(np.linalg.norm(applied)), norms[0], norms[1])
        out.append((scenario.name, figures))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=120, help="40 of each scenario")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    scenarios = plan(args.runs, "dev", NAMES)
    # Eight labs, each with its own noise, as the suite gives eight of its robots.
    jobs = [(scenarios[i::8], 7919 * (i + 1)) for i in range(8)]
    with multiprocessing.get_context("spawn").Pool(max(1, args.workers)) as pool:
        rows = [row for part in pool.map(borne, jobs) for row in part]
    worst: dict[str, float] = {}
    for name in NAMES:
        for after in AFTER_ONSET_S:
            values = np.array([f[after] for n, f in rows if n == name and after in f])
            line = f"{name:13s} +{after:.2f} s  n={len(values)}  applied "
            line += f"[{values[:, 0].min():.3f}, {values[:, 0].max():.3f}] N"
            for column, source in enumerate(SOURCES, start=1):
                error = np.abs(values[:, column] - values[:, 0])
                line += (
                    f" | {source}: [{values[:, column].min():.3f}, "
                    f"{values[:, column].max():.3f}] N, error p95 "
                    f"{np.percentile(error, 95):.3f} max {error.max():.3f}"
                )
                worst[source] = max(worst.get(source, 0.0), float(np.percentile(error, 95)))
            print(line)
    result(
        runs=len(rows),
        torques_error_p95_n=round(worst["torques"], 3),
        wrench_error_p95_n=round(worst["wrench"], 3),
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
