"""How real labs vary (LAB.md §7), as named families with ranges, drawn per trial.

Each family is off in the reproducible default (the lab as LAB.md §1–§5 fix it) and can be
switched on alone, so that what each one costs can be measured, or all together, as the
sealed evaluation runs. A :class:`Variation` is one concrete draw: everything a trial needs
to build its lab, pose, receiver and sensor. It is a pure function of the families and a key,
so the same (families, key) gives the same lab on any machine.

- ``pose``: the handover pose, and a min-jerk move of 1.6–2.4 s to it from the previous
  one. Joints 1, 3, 5 within ±32°, 2, 4, 6 within ±17°, 7 within ±60° of q_handover, the
  tool axis within ±30° of level, the object clear of the floor and the base.
- ``contact``: where the receiver's force acts, on the object's upper half: 0–6 cm above
  its centre, ±2 cm across (a moment comes with it).
- ``acts``: LAB.md §5's full ranges: pulls ±30° in elevation, rises of 0.2–0.8 s drawn
  afresh rather than around the subject's habit, pushes that let go after 0.5–6 s.
- ``structure``: each joint's servo stiffness and damping, set so that its mode at the pose
  lies at 6–14 Hz with ζ 0.2–0.5 (the nominal arm's lie at 6.7–14 Hz, ζ 0.28–0.55).
- ``sensing``: noise 0.02–0.1 N·m, bias drift up to 0.3 N·m, quantisation up to
  0.02 N·m, gain ±5 % per joint, latency 0–30 ms, 40 Hz–1 kHz, jitter up to 20 % of a
  period, up to 5 % of the samples dropped, velocity noise up to 0.005 rad/s.
- ``mismatch``: each link's mass and centre of mass, and the hand's mass, ±10–20 % off
  the controller's pinocchio model (gen3.py's tables).
- ``objects``: 0.1–1.5 kg; a bottle, a can, a mug, a box and a book, as cylinders of their
  heights.

Every draw is a lab the arm can hold: at the pose it comes from and the pose it goes to, the
gravity torques of the hand (at its drawn mass) and the object stay within ``HOLD_SHARE`` of
each joint's effort limit (LAB.md §1). With the SDH's 1.95 kg, a 1.5 kg object at LAB.md's
own pose needs 9.3 N·m of joint 6, over its 9 N·m, and the wrist sags and swings. So the
object's mass is capped at what some pose holds: at LAB.md's pose when the pose is fixed;
with the pose family, poses are drawn again (40 pairs) before the mass comes down 50 g.
The objects that reach the arm are therefore lighter than 1.5 kg: this is the 9 N·m wrist,
not a choice.

Not varied yet (said so on the issue): the receiver's hand never collides with the object
(its force is applied, not made by contact), acts never overlap, and every object is a
cylinder of the bottle's radius, so the grasp stays the one the SDH's set points make.
"""

import hashlib
import math
from dataclasses import dataclass, field

import numpy as np

from common import gen3

FAMILIES = ("pose", "contact", "acts", "structure", "sensing", "mismatch", "objects")

POSE_OFFSET_DEG = (32.0, 17.0, 32.0, 17.0, 32.0, 17.0, 60.0)
TOOL_TILT_MAX_DEG = 30.0
MOVE_S_RANGE = (1.6, 2.4)
CONTACT_HEIGHT_RANGE = (0.0, 0.06)
CONTACT_ACROSS = 0.02
MODE_HZ_RANGE = (6.0, 14.0)
DAMPING_RATIO_RANGE = (0.2, 0.5)
NOISE_NM_RANGE = (0.02, 0.1)
BIAS_NM_MAX = 0.3
QUANTUM_NM_MAX = 0.02
GAIN_ERROR = 0.05
LATENCY_S_MAX = 0.03
RATES_HZ = (40.0, 100.0, 250.0, 500.0, 1000.0)
JITTER_MAX = 0.2
DROP_MAX = 0.05
MISMATCH_RANGE = (0.10, 0.20)
OBJECT_MASS_RANGE = (0.1, 1.5)
HOLD_SHARE = 0.65  # of each joint's effort limit, for the static load at a pose
# Heights (m) of the objects of LAB.md §7, each held as a cylinder of the bottle's radius.
OBJECT_HEIGHTS = {"bottle": 0.20, "can": 0.12, "mug": 0.10, "box": 0.18, "book": 0.24}


def family_key(*parts: str) -> int:
    return int.from_bytes(hashlib.sha256("/".join(parts).encode()).digest()[:8], "little")


@dataclass(frozen=True)
class Sensing:
    """The torque sensors of one trial. The defaults are the nominal lab's (sim/lab.py)."""

    noise_nm: tuple[float, ...] = (0.06, 0.06, 0.05, 0.05, 0.02, 0.02, 0.02)
    bias_nm: tuple[float, ...] = (0.25, 0.25, 0.2, 0.2, 0.06, 0.06, 0.06)
    quantum_nm: float = 0.0
    gains: tuple[float, ...] = (1.0,) * 7
    latency_s: float = 0.0
    rate_hz: float = 40.0
    jitter: float = 0.0  # share of a period
    drop: float = 0.0  # share of samples lost
    velocity_noise: float = 0.0  # rad/s


@dataclass(frozen=True)
class Variation:
    """One concrete lab for one trial; every field at its default is the nominal lab."""

    families: frozenset[str] = frozenset()
    q: tuple[float, ...] = gen3.Q_HANDOVER
    q_from: tuple[float, ...] | None = None  # the arm moves from here first (pose family)
    move_s: float = 0.0
    contact_bottle: tuple[float, float, float] = (0.0, 0.0, 0.0)  # in the object's frame
    full_acts: bool = False
    mode_hz: tuple[float, ...] | None = None  # per joint, at the trial's pose
    damping_ratio: tuple[float, ...] | None = None
    sensing: Sensing = field(default_factory=Sensing)
    link_mass_scale: tuple[float, ...] = (1.0,) * 8  # base … bracelet
    link_com_scale: tuple[float, ...] = (1.0,) * 8
    hand_mass_scale: float = 1.0
    object_name: str = "bottle"
    object_mass: float = gen3.BOTTLE_MASS
    object_height: float = gen3.BOTTLE_HEIGHT

    @property
    def moves(self) -> bool:
        return self.q_from is not None and self.move_s > 0


def tool_axis_elevation(kinematics: gen3.Gen3Kinematics, q: np.ndarray) -> float:
    """The tool axis's angle above the horizontal (rad)."""
    _, rotation = kinematics.tool_pose(q)
    return float(math.asin(np.clip(rotation[2, 2], -1.0, 1.0)))


def holdable(q: np.ndarray, hand_mass: float, object_mass: float) -> bool:
    """Whether the arm holds hand and object at ``q`` within HOLD_SHARE of its limits."""
    loaded = gen3.Gen3Kinematics(payload_mass=hand_mass, bottle_mass=object_mass)
    limits = np.array([joint.effort for joint in gen3.JOINTS])
    return bool(np.all(np.abs(loaded.gravity(np.asarray(q))) <= HOLD_SHARE * limits))


def draw_pose(kinematics: gen3.Gen3Kinematics, rng: np.random.Generator) -> np.ndarray:
    """A handover pose: joint offsets in range, the tool within ±30° of level, the object
    clear of the floor and of the base."""
    nominal = np.asarray(gen3.Q_HANDOVER)
    spread = np.radians(POSE_OFFSET_DEG)
    for _ in range(1000):
        q = nominal + rng.uniform(-spread, spread)
        limits = [j.limit for j in gen3.JOINTS]
        if any(
            limit is not None and abs(a) > limit - 0.05 for a, limit in zip(q, limits, strict=True)
        ):
            continue
        if abs(tool_axis_elevation(kinematics, q)) > math.radians(TOOL_TILT_MAX_DEG):
            continue
        centre = kinematics.object_position(q)
        if centre[2] < 0.3 or math.hypot(centre[0], centre[1]) < 0.35:
            continue
        return q
    raise RuntimeError("no handover pose found in 1000 draws")


def draw(
    families: frozenset[str] | set[str], key: str, kinematics: gen3.Gen3Kinematics
) -> Variation:
    """The variation of the trial named ``key`` with ``families`` on."""
    unknown = set(families) - set(FAMILIES)
    if unknown:
        raise ValueError(f"unknown families {sorted(unknown)}; known: {FAMILIES}")
    on = frozenset(families)
    values: dict[str, object] = {"families": on}

    def rng(family: str) -> np.random.Generator:
        return np.random.default_rng(family_key("variation", family, key))

    if "contact" in on:
        r = rng("contact")
        values["contact_bottle"] = (
            float(r.uniform(-CONTACT_ACROSS, CONTACT_ACROSS)),
            float(r.uniform(-CONTACT_ACROSS, CONTACT_ACROSS)),
            float(r.uniform(*CONTACT_HEIGHT_RANGE)),
        )
    if "acts" in on:
        values["full_acts"] = True
    if "structure" in on:
        r = rng("structure")
        values["mode_hz"] = tuple(float(v) for v in r.uniform(*MODE_HZ_RANGE, 7))
        values["damping_ratio"] = tuple(float(v) for v in r.uniform(*DAMPING_RATIO_RANGE, 7))
    if "sensing" in on:
        r = rng("sensing")
        noise = float(r.uniform(*NOISE_NM_RANGE))
        # The wrist's sensors are quieter, as on the nominal arm (its ratios kept).
        ratios = np.asarray(Sensing.noise_nm) / Sensing.noise_nm[0]
        values["sensing"] = Sensing(
            noise_nm=tuple(float(v) for v in noise * ratios * r.uniform(0.8, 1.2, 7)),
            bias_nm=tuple(float(v) for v in r.uniform(0.0, BIAS_NM_MAX, 7) * ratios),
            quantum_nm=float(r.uniform(0.0, QUANTUM_NM_MAX)),
            gains=tuple(float(v) for v in 1.0 + r.uniform(-GAIN_ERROR, GAIN_ERROR, 7)),
            latency_s=float(r.uniform(0.0, LATENCY_S_MAX)),
            rate_hz=float(r.choice(RATES_HZ)),
            jitter=float(r.uniform(0.0, JITTER_MAX)),
            drop=float(r.uniform(0.0, DROP_MAX)),
            velocity_noise=float(r.uniform(0.0, 0.005)),
        )
    if "mismatch" in on:
        r = rng("mismatch")

        def scales(count: int) -> tuple[float, ...]:
            size = r.uniform(*MISMATCH_RANGE, count) * r.choice([-1.0, 1.0], count)
            return tuple(float(v) for v in 1.0 + size)

        values["link_mass_scale"] = scales(8)
        values["link_com_scale"] = scales(8)
        values["hand_mass_scale"] = scales(1)[0]
    if "objects" in on:
        r = rng("objects")
        name = str(r.choice(sorted(OBJECT_HEIGHTS)))
        values["object_name"] = name
        values["object_height"] = OBJECT_HEIGHTS[name]
        values["object_mass"] = float(r.uniform(*OBJECT_MASS_RANGE))
    hand_mass = gen3.HAND_MASS * float(values.get("hand_mass_scale", 1.0))  # type: ignore[arg-type]
    if "pose" in on:
        r = rng("pose")
        mass = float(values.get("object_mass", gen3.BOTTLE_MASS))  # type: ignore[arg-type]
        found = None
        while found is None:
            for _ in range(40):
                q, q_from = draw_pose(kinematics, r), draw_pose(kinematics, r)
                if holdable(q, hand_mass, mass) and holdable(q_from, hand_mass, mass):
                    found = q, q_from
                    break
            else:
                if mass <= OBJECT_MASS_RANGE[0]:
                    raise RuntimeError(f"{key}: no pair of poses holds the hand")
                mass = max(OBJECT_MASS_RANGE[0], mass - 0.05)
        q, q_from = found
        if "objects" in on:
            values["object_mass"] = mass
        values["q"], values["q_from"] = tuple(q), tuple(q_from)
        values["move_s"] = float(r.uniform(*MOVE_S_RANGE))
    elif "objects" in on:
        mass = float(values["object_mass"])  # type: ignore[arg-type]
        while mass > OBJECT_MASS_RANGE[0] and not holdable(
            np.asarray(gen3.Q_HANDOVER), hand_mass, mass
        ):
            mass -= 0.05
        values["object_mass"] = max(mass, OBJECT_MASS_RANGE[0])
    return Variation(**values)  # type: ignore[arg-type]


def parse_families(text: str) -> frozenset[str]:
    """``"all"``, ``"none"`` or a comma list, as the command lines take them."""
    if text in ("", "none"):
        return frozenset()
    if text == "all":
        return frozenset(FAMILIES)
    names = frozenset(part.strip() for part in text.split(",") if part.strip())
    unknown = names - set(FAMILIES)
    if unknown:
        raise ValueError(f"unknown families {sorted(unknown)}; known: {', '.join(FAMILIES)}")
    return names
