"""``python -m tools.calibrate_grasps``: where the SDH's grasps settle on each object.

A lab reset leaves the hand as a finished grasp does, so that a grasp command has next to
nothing to do (sim/lab.py). For the bottle those set points were found by running the
thesis's controllers in the lab; this does the same for every object of the catalogue:
from a light touch (the pads just on the object) the gripper's own GraspController runs on
the simulated pads until it halts, and the set points it halts at are printed as the table
``sim/lab.py`` keeps (``OBJECT_GRASPS``, degrees, axes 0…6). It starts from the hand open,
as the gripper service's grasp does; a grasp that does not halt is an error.
"""

import argparse
import json

import numpy as np

from common.objects import CATALOGUE
from services.gripper.control import (
    OPEN_POSE_DEG,
    PINCH,
    POWER,
    GraspController,
    pad_pressure_percent,
)
from sim.lab import GRASPS_FILE, Lab

STEP_S = 0.02  # the gripper service's 50 Hz
MAX_STEPS = 600


def settle(lab: Lab, grasp: str) -> tuple[dict[str, list[float]], list[float]]:
    """Set points and finger positions (degrees) where the controller halts, and the pads'
    pressures (%) there."""
    lab.reset(grasp=grasp, keep_clock=False, step=False)
    lab.armed_at = float("inf")  # the weld holds it while the pads find it
    opened = np.radians(OPEN_POSE_DEG)
    lab.set_finger_targets(opened)
    lab.data.qpos[lab.sdh_qpos] = opened
    lab.step(0.4)
    controller = GraspController(POWER if grasp == "power" else PINCH)
    setpoint = np.degrees(lab.data.ctrl[lab.sdh_actuators])
    for _ in range(MAX_STEPS):
        pads = lab.tactile()
        setpoint = controller.step(pads, setpoint, STEP_S)
        if controller.done:
            break
        lab.set_finger_targets(np.radians(setpoint))
        lab.step(STEP_S)
    if not controller.done:
        raise RuntimeError(f"{lab.held.name}: the {grasp} grasp did not halt")
    halted = {
        "setpoint": [round(float(v), 2) for v in setpoint],
        "position": [round(float(v), 2) for v in np.degrees(lab.finger_positions())],
    }
    return halted, [round(float(v), 1) for v in pad_pressure_percent(lab.tactile())]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.calibrate_grasps", description=__doc__)
    parser.add_argument("--objects", default=",".join(n for n in CATALOGUE if n != "bottle"))
    parser.add_argument(
        "--write",
        action="store_true",
        help=f"update {GRASPS_FILE.relative_to(GRASPS_FILE.parents[1])} with what it finds",
    )
    args = parser.parse_args(argv)
    table: dict[str, dict[str, dict[str, list[float]]]] = {}
    for name in args.objects.split(","):
        lab = Lab(held=name)
        table[name] = {}
        for grasp in CATALOGUE[name].grasps:
            setpoints, pressures = settle(lab, grasp)
            table[name][grasp] = setpoints
            print(f"# {name} {grasp}: pads at {pressures} %")
        lab.close()
    print(json.dumps(table))
    if args.write:
        kept = json.loads(GRASPS_FILE.read_text()) if GRASPS_FILE.is_file() else {}
        GRASPS_FILE.write_text(json.dumps({**kept, **table}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
