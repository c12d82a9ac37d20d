"""Issue 18's adversarial scenario suite at full size: ≥ 500 runs, development or sealed.

``handover scenarios`` (tools/scenarios.py) plays the scenarios of sim/scenarios.py through
a real torque_classifier and fusion, the detector played as seeing a wrapped hand throughout.
``--population dev`` (subjects sc01–sc30) is the one to develop on; ``--population sealed``
(tools/scenarios.py's ``SEALED_ROUND``: tb01–tb30 next, never used; sz01–sz30 were spent at
4cd6aa9, sy01–sy30 at 59aa8c0, sx01–sx30 at c7752d0, sw01–sw30 at 2e0a71d, sv01–sv30 at
b949f09, su01–su30 at fce4952, st01–st30 at 908e55c, ss01–ss30 at d25730b, sr01–sr30 at
f1aec6a, sq01–sq30 at 646f9c1, sp01–sp30 at cbc5866, so01–so30 at b97c3fc, sn01–sn30 at
aa32471, sm01–sm30 at 41c6979, sl01–sl30 at 7a5cf9c, sk01–sk30 at 4206940, sj01–sj30 at
0df5bdd, si01–si30 at ad73bd2, sh01–sh30 at e24b04c, sg01–sg30 at 5caa88b, sf01–sf30 at
3b3e068, se01–se30 at b05db6a, sd01–sd30 at 54864a7, sb01–sb30 at 26254d5, sa01–sa30 at
828c678, ta01–ta30 at 9f2fac0) runs once, on a committed tree only, its report written to
``docs/study/scenarios-sealed-<commit>/``.

``--detector real`` runs them in the simulated world instead, through the whole pipeline
with the real fingertip detector on the rendered frames, one robot in real time: 26 runs
(2 of each scenario) by default, the sealed report in
``docs/study/scenarios-real-sealed-<commit>/``.

``--wrist-sensor`` (played detector) gives the arm a wrist F/T sensor too, the world's, and
fusion's push guard reads it (``--push-guard-source wrench``); its sealed report goes to
``docs/study/scenarios-wrist-sealed-<commit>/``. A sealed round run with and without it,
at one commit, spends the round once.

Targets (issue 18): no false release in ≥ 500 runs; ≥ 99 % of receiving acts released.

Run: .venv/bin/python -m bench.bench_scenarios --population dev|sealed [--runs 520]
     [--robots 16] [--detector played|real] [--wrist-sensor] [--out DIR]
"""

import argparse
import json
import sys
from pathlib import Path

from bench._harness import ROOT, result, sealed_commit
from tools import scenarios


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--population", choices=("dev", "sealed"), default="dev")
    parser.add_argument("--runs", type=int)
    parser.add_argument("--robots", type=int, default=16)
    parser.add_argument("--detector", choices=("played", "real"), default="played")
    parser.add_argument("--wrist-sensor", action="store_true")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    real = args.detector == "real"
    runs = args.runs or (26 if real else 520)
    kind = "scenarios-real" if real else "scenarios-wrist" if args.wrist_sensor else "scenarios"
    out = args.out or ROOT / f"build/{kind}-dev"
    if args.population == "sealed":
        if runs < (26 if real else 500):
            parser.error(
                "the sealed run is the whole suite: --runs 500 (26 with the real detector)"
            )
        _, out = sealed_commit(kind)
    command = [
        "--runs", str(runs), "--robots", str(args.robots), "--detector", args.detector,
        "--out", str(out), *(["--wrist-sensor"] if args.wrist_sensor else []),
    ]  # fmt: skip
    status = scenarios.run_population(command, args.population)
    if status != 0:
        return status
    summary = json.loads((out / "summary.json").read_text())
    false, received = summary["false_release_rate"], summary["receiving_released"]
    result(
        population=args.population,
        detector=args.detector,
        wrist_sensor=args.wrist_sensor,
        runs=summary["runs"],
        false_releases=false["count"],
        false_release_wilson_high=false["wilson95"][1],
        receiving_released=received["rate"],
        receiving_wilson_low=received["wilson95"][0],
        latency_p50_ms=(summary["latency_ms"] or {}).get("p50", "nan"),
        latency_p90_ms=(summary["latency_ms"] or {}).get("p90", "nan"),
        commit=summary["commit"],
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
