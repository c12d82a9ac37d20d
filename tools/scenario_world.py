"""Adversarial scenarios in the simulated world, seen by the real fingertip detector.

``handover scenarios --detector real`` runs the whole pipeline as ``handover experiment``
does (router, world, robot_bridge, gripper, torque_classifier, fingertip_detector, fusion),
one robot, and plays each scenario as one trial of the world (``sim/trial?scenario=…``):
the receiver's hand bumps, pushes and grasps in the camera's view as the acts go, and the
detector's verdicts on the rendered frames, not a played "grasped", pair with the
classifier's estimates. Each trial is set up like the study's (world reset, the gripper's
pinch, fusion holding), and timed on the world's clock, which lags ours on a loaded CPU.

A run is scored from the decisions fusion published: a keep scenario must see no release;
a release scenario a release whose stamp is no earlier than the receiving act's onset
(world clock), within the scenario's length. The latency is that stamp less the onset.
"""

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from common import schemas
from common.session import ZenohSettings, open_session
from sim.scenarios import Scenario
from tools.lab_client import PIPELINE, Lab, wait_for_pipeline
from tools.launcher import Child, Supervisor, plan_children
from tools.scenario_play import Scored

log = logging.getLogger("handover.scenarios")
ROBOT = "gen3"
AFTER_S = 1.0  # after the scenario's end: the last window's decision comes in


class WorldRun(Scored):
    """One scenario's outcome in the world, with the attributes the report reads."""

    def __init__(
        self, scenario: Scenario, info: dict[str, Any], decisions: list, setups: int = 1
    ) -> None:
        self.robot = ROBOT
        self.setups = setups  # set-ups it took (a grasp that did not close is set up again)
        self.let_go = True  # the gripper began to open on the first release (if there was one)
        self.scenario = scenario
        self.releases = [d for d in decisions if d.release]
        self.keeps = [d.reason for d in decisions if not d.release and d.action]
        self.estimates: list[str] = []
        self.onset_ns = info.get("receiving_onset_ns")
        first = self.releases[0] if self.releases else None
        self.release_reason = first.reason if first else ""
        self.release_stamp_ns = first.stamp_ns if first else None

    def times_ns(self) -> tuple[int | None, int | None]:
        return self.release_stamp_ns, self.onset_ns


def run_one(lab: Lab, scenario: Scenario, grasp: str = "pinch") -> WorldRun:
    setups = lab.set_up(grasp, f"{scenario.name} {scenario.subject}")
    with lab.lock:
        lab.decisions = []
        let_go_before = lab.let_go_seen
    selector = (
        f"{lab.prefix}/sim/trial?scenario={scenario.name};subject={scenario.subject};"
        f"index={scenario.index}"
    )
    info = lab.query(selector)
    if not info.get("ok"):
        raise RuntimeError(f"the world refused the scenario: {info.get('error')}")
    ends_ns = info["ends_ns"] + round(AFTER_S * 1e9)
    wall_limit = time.monotonic() + 10 * (scenario.duration_s + AFTER_S) + 30
    while time.monotonic() < wall_limit:
        time.sleep(0.05)
        result = lab.query(f"{lab.prefix}/sim/result", timeout=2.0)
        with lab.lock:
            released = any(d.release for d in lab.decisions)
        if released or result["now_ns"] >= ends_ns or result["object"] != "robot":
            break
    else:
        raise RuntimeError("the world's clock stalled during the scenario")
    time.sleep(0.2)
    with lab.lock:
        decisions: list[schemas.ReleaseDecision] = list(lab.decisions)
    run = WorldRun(scenario, info, decisions, setups)
    first = next((d for d in decisions if d.release), None)
    if first is not None and not lab.wait_for_let_go(let_go_before):
        # Scored from the decision all the same; the next set-up is safe, the command stale.
        log.warning("the gripper did not act on release decision %d", first.seq)
        run.let_go = False
    return run


@dataclass
class WorldHooks:
    """What a longer run in the world (bench/soak_world.py) adds to the suite's."""

    record_dir: str | None = None  # a recorder of handover/** too, a new file every 5 min
    until: float | None = None  # time.monotonic(): no scenario starts after it
    started: Callable[[list[Child]], None] | None = None  # the pipeline is up
    finished: Callable[[], None] | None = None  # the runs are over, the pipeline still up


def run_in_world(
    scenarios: list[Scenario],
    policy: str,
    fusion_args: list[str],
    endpoint: str,
    hooks: WorldHooks | None = None,
) -> list[WorldRun]:
    hooks = hooks or WorldHooks()
    extra = {
        "world": ["--looks", "random"],
        "fusion": ["--policy", policy, *fusion_args],
        "recorder": ["--split-minutes", "5"],
    }
    children = plan_children(
        ROBOT,
        endpoint,
        endpoint,
        services=[*PIPELINE, "fusion"],
        record_dir=hooks.record_dir,
        extra=extra,
    )
    supervisor = Supervisor(children, threading.Event())
    watcher = threading.Thread(target=supervisor.supervise, daemon=True)
    runs: list[WorldRun] = []
    try:
        supervisor.start_all()
        watcher.start()
        session = open_session(ZenohSettings(connect=[endpoint], connect_timeout_s=30))
        lab = Lab(session, ROBOT)
        try:
            wait_for_pipeline(lab, 90.0, (*PIPELINE, "fusion"))
            if hooks.started is not None:
                hooks.started(children)
            for k, scenario in enumerate(scenarios, 1):
                if hooks.until is not None and time.monotonic() >= hooks.until:
                    break
                run = run_one(lab, scenario)
                runs.append(run)
                log.info("%d/%d %s %s: %s", k, len(scenarios), scenario.name,
                         scenario.subject, run.outcome)  # fmt: skip
            if hooks.finished is not None:
                hooks.finished()
        finally:
            lab.close()
            session.close()
    finally:
        supervisor.stop.set()
        supervisor.stop_all()
    return runs
