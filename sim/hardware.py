"""The hardware faces of the simulated lab: what the bridges talk to instead of a robot.

They live under ``simhw/{robot}/…``, outside the public ``handover/**`` space (and so out
of recordings), and mirror the real devices closely enough that a bridge's sim backend and
its real backend share everything but the transport:

- ``simhw/{robot}/arm/feedback``, like Kortex ``BaseCyclic.Feedback`` (1 kHz UDP): msgpack
  ``{frame_id, stamp_ns, actuators: [{position °, velocity °/s, torque N·m, …}]}``, and
  ``wrist_wrench: {force N, torque N·m}``, a wrist F/T sensor at the flange in the tool
  frame's axes, the wrench the hand side applies to it (a Gen3 has none: this stands in for
  a ROS 2 arm's, ``handover emulate ros2-arm``);
- ``simhw/{robot}/camera/color``, the wrist camera's colour stream: msgpack
  ``{stamp_ns, width, height, encoding: "rgb8", data}``;
- ``simhw/{robot}/camera/depth``, its depth stream: the same with ``"16UC1"`` millimetres;
- ``simhw/{robot}/camera/intrinsics`` (queryable), like Kortex VisionConfig's intrinsics:
  JSON ``{width, height, fx, fy, cx, cy, depth_scale}``;
- ``simhw/{robot}/sdh`` (queryable), the SDH's RS232 line protocol: one command line in,
  its reply line out.

The SDH subset: ``p=a0,…,a6`` target angles (°) → ``P=…``; ``v=…`` target speeds (°/s) →
``V=…``; ``m`` move to the targets at those speeds → ``M=<s>``; ``stop`` → ``STOP``;
``pos`` → ``POS=…`` actual angles; ``vel`` → ``VEL=…``; ``ver`` → ``VER=…``; the bring-up's
``con=0`` (pose control; 1 and 2, velocity control, are not emulated: E3), ``ilim=…`` motor
currents (A) and ``power=…`` (0 or 1 an axis; an unpowered axis holds where it is); and,
standing in for the DSACON32m tactile controller, ``tactile`` → ``TACTILE=`` 6 × 13 × 6
values. The simulated hand starts powered, as the lab's world resets keep it (a reset is
not a power cycle), so a client that skips the bring-up still moves it.
Axis 0 is the base rotation, then (proximal, distal) of fingers 1, 2, 3. Errors are ``E<n>``.
"""

import math
import re

import numpy as np

ROOT = "simhw"
SDH_AXES = 7
SDH_VERSION = "sim-0.1"
SDH_LIMITS_DEG = [(0.0, 90.0)] + [(-90.0, 90.0)] * 6
SDH_MAX_SPEED_DEG_S = 100.0
SDH_MAX_CURRENT_A = 1.0
E_UNKNOWN, E_RANGE, E_FORMAT = 1, 3, 4
_NUMBER = r"[-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?"
_VECTOR = re.compile(rf"^({_NUMBER})(?:,({_NUMBER})){{{SDH_AXES - 1}}}$")


def key(robot: str, name: str) -> str:
    return f"{ROOT}/{robot}/{name}"


def kortex_feedback(
    frame_id: int,
    stamp_ns: int,
    position: np.ndarray,
    velocity: np.ndarray,
    torque: np.ndarray,
    wrist: tuple[np.ndarray, np.ndarray] | None = None,
) -> dict:
    """The arm's state as Kortex reports it: degrees in [0, 360), degrees per second; and,
    given ``wrist``, a wrist F/T sensor's reading (which a Gen3 does not have)."""
    extra = {}
    if wrist is not None:
        extra["wrist_wrench"] = {
            "force": [float(v) for v in wrist[0]],
            "torque": [float(v) for v in wrist[1]],
        }
    return extra | {
        "frame_id": frame_id,
        "stamp_ns": stamp_ns,
        "actuators": [
            {
                "position": math.degrees(p) % 360.0,
                "velocity": math.degrees(v),
                "torque": float(t),
                "current_motor": float(t) / 11.0,
                "temperature_motor": 32.0,
            }
            for p, v, t in zip(position, velocity, torque, strict=True)
        ],
    }


def _format(values: np.ndarray) -> str:
    return ",".join(f"{v:.3f}" for v in values)


class SdhEmulator:
    """The SDH's command interpreter over the simulated hand (angles in degrees)."""

    def __init__(self, initial_deg: np.ndarray, powered: np.ndarray | None = None) -> None:
        self.target_deg = np.array(initial_deg, dtype=float)
        self.speed_deg_s = np.full(SDH_AXES, 40.0)
        self.goal_deg = np.array(initial_deg, dtype=float)  # what the axes are moving to
        self.powered = np.ones(SDH_AXES, bool) if powered is None else np.array(powered, bool)
        self.current_a = np.full(SDH_AXES, 0.5)
        self.controller = 0

    def command(
        self, line: str, actual_deg: np.ndarray, actual_vel: np.ndarray, tactile: np.ndarray
    ) -> str:
        text = line.strip()
        name, _, argument = text.partition("=")
        name = name.strip().lower()
        if name in ("power", "ilim"):
            return self._axis_settings(name, argument)
        if name == "con":
            if argument and argument.strip() != "0":
                return f"E{E_RANGE if argument.strip() in ('1', '2') else E_FORMAT}"
            return f"CON={self.controller}"
        if name in ("p", "v"):
            if not argument:
                current = self.target_deg if name == "p" else self.speed_deg_s
                return f"{name.upper()}={_format(current)}"
            if not _VECTOR.match(argument.replace(" ", "")):
                return f"E{E_FORMAT}"
            values = np.array([float(v) for v in argument.split(",")])
            if name == "p":
                if any(
                    v < lo or v > hi for v, (lo, hi) in zip(values, SDH_LIMITS_DEG, strict=True)
                ):
                    return f"E{E_RANGE}"
                self.target_deg = values
            else:
                if (values < 0).any() or (values > SDH_MAX_SPEED_DEG_S).any():
                    return f"E{E_RANGE}"
                self.speed_deg_s = values
            return f"{name.upper()}={_format(values)}"
        if argument:
            return f"E{E_FORMAT}"
        if name == "m":
            self.goal_deg = self.target_deg.copy()
            distance = np.abs(self.goal_deg - actual_deg)
            duration = float(np.max(distance / np.maximum(self.speed_deg_s, 1e-6)))
            return f"M={duration:.3f}"
        if name == "stop":
            self.goal_deg = np.array(actual_deg, dtype=float)
            return "STOP"
        if name == "pos":
            return f"POS={_format(actual_deg)}"
        if name == "vel":
            return f"VEL={_format(actual_vel)}"
        if name == "ver":
            return f"VER={SDH_VERSION}"
        if name == "tactile":
            return "TACTILE=" + ",".join(str(int(v)) for v in np.asarray(tactile).ravel())
        return f"E{E_UNKNOWN}"

    def _axis_settings(self, name: str, argument: str) -> str:
        current = self.powered.astype(int) if name == "power" else self.current_a
        if not argument:
            return f"{name.upper()}=" + ",".join(f"{v:g}" for v in current)
        if not _VECTOR.match(argument.replace(" ", "")):
            return f"E{E_FORMAT}"
        values = np.array([float(v) for v in argument.split(",")])
        if name == "power":
            if not np.isin(values, (0.0, 1.0)).all():
                return f"E{E_RANGE}"
            self.powered = values.astype(bool)
        else:
            if (values < 0).any() or (values > SDH_MAX_CURRENT_A).any():
                return f"E{E_RANGE}"
            self.current_a = values
        return f"{name.upper()}=" + ",".join(f"{v:g}" for v in values)

    def setpoint(self, current_setpoint_deg: np.ndarray, dt: float) -> np.ndarray:
        """The axes' position set points after ``dt``: toward the goal at the set speeds."""
        step = self.speed_deg_s * dt * self.powered
        delta = np.clip(self.goal_deg - current_setpoint_deg, -step, step)
        return current_setpoint_deg + delta
