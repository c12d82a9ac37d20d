"""Per-sample cost: what one joint state costs the classifier's and fusion's logic, no I/O.

Scale is set by this work: one torque_classifier (or fusion) does it for every joint state
of every robot it serves, 40 a second each. The classifier's :class:`RobotPipeline` (the
committed wrench and early models: resampling, the onset rule, the motion rule, the
wrench) and fusion's :class:`ReleaseMachine` (policy fusion, holding, with and without the
push guard) are fed 4000 joint states of an arm at rest, as the live services receive
them; the figure is the mean wall time per joint state over ``--rounds`` rounds, the best
round reported (the others are the machine's noise). ``fusion_wrench_us``: the push guard
on a wrist F/T sensor (``--push-guard-source wrench``), a ``Wrench/1`` beside each joint
state; the figure is per joint state and its wrench together. ``classifier_warmup_us``: the
classifier over the first 2 s of a stream that restarts (the onset rule's warm-up in it).
``classifier_acts_us``: the classifier over the development scenarios' acts (one of each
of the 13, ``sim/scenarios.py``, simulated once), where windows are cut and the early
model classifies each act's prefixes: the work of a robot whose receiver acts.

Run: .venv/bin/python -m bench.bench_per_sample [--rounds 3]
"""

import argparse
import functools
import time

import numpy as np

from bench._harness import result
from common import gen3, schemas

SAMPLES = 4000
PERIOD_NS = 25_000_000
T0 = 1_800_000_000_000_000_000
REST = np.array([0.3, -12.0, 0.4, -5.0, 0.1, -2.0, 0.05])


def _efforts() -> np.ndarray:
    return REST + np.random.default_rng(0).normal(0.0, 0.03, (SAMPLES, 7))


def classifier_us() -> float:
    from services.torque_classifier.model import Classifier
    from services.torque_classifier.pipeline import RobotPipeline
    from services.torque_classifier.service import DEFAULT_EARLY_MODEL, DEFAULT_MODEL

    pipeline = RobotPipeline(Classifier.load(DEFAULT_MODEL), Classifier.load(DEFAULT_EARLY_MODEL))
    position, velocity = np.asarray(gen3.Q_HANDOVER), np.zeros(7)
    efforts = _efforts()
    started = time.perf_counter()
    for k, effort in enumerate(efforts):
        pipeline.push(T0 + k * PERIOD_NS, position, velocity, effort)
    return (time.perf_counter() - started) / SAMPLES * 1e6


def classifier_warmup_us(restarts: int = 40) -> float:
    """The first 2 s of a stream that (re)starts, per joint state: the onset rule learns the
    noise in its first second (a stream restarts at a gap over MAX_GAP_S; the scale bench's
    fleet pauses between trials, so its streams restart at each one)."""
    from services.torque_classifier.model import Classifier
    from services.torque_classifier.pipeline import RobotPipeline
    from services.torque_classifier.service import DEFAULT_EARLY_MODEL, DEFAULT_MODEL

    pipeline = RobotPipeline(Classifier.load(DEFAULT_MODEL), Classifier.load(DEFAULT_EARLY_MODEL))
    position, velocity = np.asarray(gen3.Q_HANDOVER), np.zeros(7)
    efforts = _efforts()[:80]
    elapsed = 0.0
    for restart in range(restarts):
        pipeline.restart()
        t0 = T0 + restart * 10 * 1_000_000_000
        started = time.perf_counter()
        for k, effort in enumerate(efforts):
            pipeline.push(t0 + k * PERIOD_NS, position, velocity, effort)
        elapsed += time.perf_counter() - started
    return elapsed / (restarts * len(efforts)) * 1e6


def classifier_acts_us() -> float:
    from services.torque_classifier.model import Classifier
    from services.torque_classifier.pipeline import RobotPipeline
    from services.torque_classifier.service import DEFAULT_EARLY_MODEL, DEFAULT_MODEL

    main, early = Classifier.load(DEFAULT_MODEL), Classifier.load(DEFAULT_EARLY_MODEL)
    position, velocity = np.asarray(gen3.Q_HANDOVER), np.zeros(7)
    elapsed, samples = 0.0, 0
    for torques in _act_torques():
        pipeline = RobotPipeline(main, early)
        started = time.perf_counter()
        for k, effort in enumerate(torques):
            pipeline.push(T0 + k * PERIOD_NS, position, velocity, effort)
        elapsed += time.perf_counter() - started
        samples += len(torques)
    return elapsed / samples * 1e6


@functools.cache
def _act_torques() -> tuple[np.ndarray, ...]:
    from sim.scenarios import NAMES, plan_scenario
    from tools.scenario_play import simulate_torques

    plans = [plan_scenario(name, f"sc{k + 1:02d}", k) for k, name in enumerate(NAMES)]
    return tuple(simulate_torques(plans, seed=17))


def fusion_us(push_guard_n: float, source: str = "torques") -> float:
    from services.fusion.machine import FusionConfig, ReleaseMachine

    config = FusionConfig(policy="fusion", push_guard_n=push_guard_n, push_guard_source=source)
    machine = ReleaseMachine(config)
    for service in ("robot_bridge", "gripper", "torque_classifier", "fingertip_detector"):
        machine.liveliness(service, True)
    states = [
        schemas.JointState(
            stamp_ns=T0 + k * PERIOD_NS,
            seq=k,
            robot="gen3",
            name=list(schemas.JOINT_NAMES),
            position=list(gen3.Q_HANDOVER),
            velocity=[0.0] * 7,
            effort=effort.tolist(),
        )
        for k, effort in enumerate(_efforts())
    ]
    machine.joint_state(states[0], 0)
    grasp = schemas.GripperState(
        stamp_ns=T0, seq=0, robot="gen3", joints=[0.0] * 7, grasp="pinch", holding=True
    )
    machine.gripper(grasp, 0)
    noise = np.random.default_rng(1).normal(0.0, 0.1, (SAMPLES, 3))
    wrenches = [
        schemas.Wrench(
            stamp_ns=s.stamp_ns,
            seq=s.seq,
            robot="gen3",
            force=f.tolist(),
            torque=[0.0] * 3,
            source="ft_sensor",
        )
        for s, f in zip(states, noise, strict=True)
    ]
    started = time.perf_counter()
    for k, state in enumerate(states[1:], 1):
        machine.joint_state(state, k * PERIOD_NS)
        if source == "wrench":
            machine.wrench(wrenches[k], k * PERIOD_NS)
    return (time.perf_counter() - started) / (SAMPLES - 1) * 1e6


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args(argv)
    figures = {
        "classifier_us": min(classifier_us() for _ in range(args.rounds)),
        "classifier_warmup_us": min(classifier_warmup_us() for _ in range(args.rounds)),
        "classifier_acts_us": min(classifier_acts_us() for _ in range(args.rounds)),
        "fusion_us": min(fusion_us(3.0) for _ in range(args.rounds)),
        "fusion_without_push_guard_us": min(fusion_us(0.0) for _ in range(args.rounds)),
        "fusion_wrench_us": min(fusion_us(3.0, "wrench") for _ in range(args.rounds)),
    }
    result(bench="per_sample", **{k: round(v, 1) for k, v in figures.items()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
