"""The simulated lab as MJCF, generated from the same tables as the pinocchio model.

Frames (tool frame of the Gen3 in the handover pose): tool z points from the robot toward
the receiver (world +x), tool y points up (world +z). The SDH's three fingers flex about
axes parallel to the bottle's (vertical) axis: the thumb (finger 2) on tool +x, fingers 1
and 3 on tool −x. The bottle is a free body held by a weld that stands for static friction
while the fingers squeeze it; a second weld ties it to the receiver's hand when they take it.
The receiver's hand is a mocap body: it is seen by the camera, and its action reaches the
arm as the force profile applied at the bottle (LAB.md §5).
"""

import math
from dataclasses import dataclass

import numpy as np

from common import gen3
from common.objects import DEFAULT_OBJECT, HeldObject, held_object

# SDH geometry (m): phalanx lengths, pad size, where the fingers leave the palm.
PROXIMAL_LENGTH = 0.0865
DISTAL_LENGTH = 0.068
PAD_LENGTH = {"proximal": 0.060, "distal": 0.050}
PAD_WIDTH = 0.024
PAD_THICKNESS = 0.004
FINGER_BASE_Z = 0.095
FINGER_BASE_X = 0.046
FINGER_1_3_Y = 0.022
FINGER_LINK_MASS = 0.06
# Mean height (tool z) of the finger links' centres of mass in the grasp: proximal links
# straight, distal links flexed by about 1.1 rad.
FINGER_COM_Z_GRASPED = (
    FINGER_BASE_Z
    + PROXIMAL_LENGTH / 2
    + FINGER_BASE_Z
    + PROXIMAL_LENGTH
    + math.cos(1.1) * DISTAL_LENGTH / 2
) / 2
SDH_JOINTS = (
    "sdh_rotation",
    "sdh_f1_proximal",
    "sdh_f1_distal",
    "sdh_f2_proximal",
    "sdh_f2_distal",
    "sdh_f3_proximal",
    "sdh_f3_distal",
)
PAD_NAMES = tuple(f"pad_f{f}_{part}" for f in (1, 2, 3) for part in ("proximal", "distal"))

# Position-mode stiffness of the Gen3's joints (N·m/rad) and damping (N·m·s/rad).
ARM_KP = (3000.0, 3000.0, 3000.0, 3000.0, 800.0, 800.0, 800.0)
ARM_KV = (60.0, 60.0, 60.0, 60.0, 8.0, 8.0, 8.0)
ARM_ARMATURE = (0.4, 0.4, 0.3, 0.3, 0.1, 0.1, 0.1)

CAMERA_POS_TOOL, CAMERA_TILT_DEG, CAMERA_FOVY_DEG = (
    gen3.CAMERA_POS_TOOL,
    gen3.CAMERA_TILT_DEG,
    gen3.CAMERA_FOVY_DEG,
)


# Textures a material may wear (domain randomisation); "plain" is flat white. They are grey
# and white so that a material's colour tints them. A randomised material always wears one:
# switching a material between a texture and none leaves the renderer's output depending
# on what it drew before, which would make the dataset depend on the order of its frames.
TEXTURES = ("plain", "checker", "speckle", "gradient", "stripes")
# Materials whose colour and texture the lab can change at run time.
LOOKS = ("skin", "sleeve", "bottle", "background", "wall", "occluder")


@dataclass(frozen=True)
class Appearance:
    """What domain randomisation may vary; the defaults are the thesis's lab.

    Colours are RGB in [0, 1]; textures are names from :data:`TEXTURES`. The occluder is an
    object that may come between camera and hand: ``occluder_pos`` in the camera's optical
    frame (None: out of sight).
    """

    skin_rgb: tuple[float, float, float] = (0.87, 0.68, 0.56)
    sleeve_rgb: tuple[float, float, float] = (0.15, 0.2, 0.45)
    bottle_rgb: tuple[float, float, float] = (0.95, 0.95, 0.95)
    background_rgb: tuple[float, float, float] = (0.55, 0.55, 0.5)
    wall_rgb: tuple[float, float, float] = (0.55, 0.55, 0.5)
    occluder_rgb: tuple[float, float, float] = (0.3, 0.3, 0.3)
    bottle_texture: str = "plain"
    background_texture: str = "plain"
    wall_texture: str = "plain"
    sleeve_texture: str = "plain"
    occluder_texture: str = "plain"
    skin_texture: str = "plain"
    gloved: bool = False  # the hand's colour is a glove's: nails take it too
    light_diffuse: float = 0.8
    light_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # from above the bottle (m)
    ambient: float = 0.35
    occluder_pos: tuple[float, float, float] | None = None
    occluder_size: tuple[float, float, float] = (0.02, 0.02, 0.02)

    def __post_init__(self) -> None:
        for name in LOOKS:
            texture = getattr(self, f"{name}_texture", "plain")
            if texture not in TEXTURES:
                raise ValueError(f"{name}_texture {texture!r} must be one of {TEXTURES}")


def nail_rgb(skin_rgb: tuple[float, float, float]) -> tuple[float, float, float]:
    """Nails: the skin's tone, paler and pinker."""
    pale = (0.96, 0.82, 0.80)
    return tuple(0.45 * s + 0.55 * p for s, p in zip(skin_rgb, pale, strict=True))  # type: ignore[return-value]


def _vec(values: tuple[float, ...] | list[float]) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def _arm_bodies() -> tuple[str, str]:
    """The chain base → bracelet as nested bodies (opening tags, closing tags)."""
    base = gen3.INERTIALS["base"]
    opening = [
        f'<body name="base"><inertial pos="{_vec(base.com)}" mass="{base.mass}" '
        f'diaginertia="{_vec(base.diagonal)}"/>'
        '<geom type="cylinder" size="0.045 0.075" pos="0 0 0.075" material="arm"/>'
    ]
    for index, joint in enumerate(gen3.JOINTS):
        inertial = gen3.INERTIALS[joint.child]
        limit = "" if joint.limit is None else f' range="{-joint.limit} {joint.limit}"'
        link_end = joint.xyz if index + 1 >= len(gen3.JOINTS) else gen3.JOINTS[index + 1].xyz
        opening.append(
            f'<body name="{joint.child}" pos="{_vec(joint.xyz)}" euler="{_vec(joint.rpy)}">'
            f'<inertial pos="{_vec(inertial.com)}" mass="{inertial.mass}" '
            f'diaginertia="{_vec(inertial.diagonal)}"/>'
            f'<joint name="{joint.name}" axis="0 0 1"{limit} armature="{ARM_ARMATURE[index]}" '
            f'damping="0.5" actuatorfrcrange="{-joint.effort} {joint.effort}"/>'
            f'<geom type="capsule" fromto="0 0 0 {_vec(link_end)}" size="0.04" material="arm"/>'
        )
    return "".join(opening), "</body>" * (len(gen3.JOINTS) + 1)


def _finger(number: int, side: float, y: float, rotating: bool) -> str:
    """One SDH finger; ``side`` +1 on tool +x (the thumb), −1 on tool −x."""
    axis = f"0 {-side:g} 0"  # positive angle flexes the finger toward the bottle's axis
    pad_x = -side * (0.009 + PAD_THICKNESS / 2)
    rotation = (
        '<joint name="sdh_rotation" axis="0 0 1" range="0 1.5708" damping="0.2" armature="0.01"/>'
        if rotating and number == 1
        else ""
    )
    parts = []
    for part, length in (("proximal", PROXIMAL_LENGTH), ("distal", DISTAL_LENGTH)):
        pad_len = PAD_LENGTH[part]
        parts.append(
            f'<body name="f{number}_{part}" pos="{"0 0 " + str(PROXIMAL_LENGTH) if part == "distal" else "0 0 0"}">'
            f'<inertial pos="0 0 {length / 2}" mass="{FINGER_LINK_MASS}" diaginertia="2e-5 2e-5 5e-6"/>'
            f'<joint name="sdh_f{number}_{part}" axis="{axis}" range="-1.5708 1.5708" '
            'damping="0.05" armature="0.005"/>'
            f'<geom type="box" size="0.009 0.013 {length / 2}" pos="0 0 {length / 2}" material="sdh"/>'
            f'<geom name="pad_f{number}_{part}" type="box" class="pad" '
            f'size="{PAD_THICKNESS / 2} {PAD_WIDTH / 2} {pad_len / 2}" '
            f'pos="{pad_x} 0 {length / 2 + 0.004}"/>'
            + (
                f'<site name="f{number}_tip" pos="0 0 {length}" size="0.004"/>'
                if part == "distal"
                else ""
            )
        )
    # The rotation axis turns fingers 1 and 3 in opposite directions (an equality couples them).
    base_joint = (
        rotation
        if number == 1
        else (
            '<joint name="sdh_rotation_f3" axis="0 0 -1" range="0 1.5708" damping="0.2" '
            'armature="0.01"/>'
            if rotating
            else ""
        )
    )
    return (
        f'<body name="f{number}_base" pos="{side * FINGER_BASE_X} {y} {FINGER_BASE_Z}">'
        '<inertial pos="0 0 0" mass="0.001" diaginertia="1e-7 1e-7 1e-7"/>'
        f"{base_joint}{parts[0]}{parts[1]}</body></body></body>"
    )


# Where a receiver's hand waits between acts: behind the wall, out of the camera's sight.
# (In front of it, the wrist camera saw both hands far off in every frame with nobody there:
# unlabelled hands, which MediaPipe rightly found.) The left hand waits at −y.
RECEIVER_PARKED = (3.0, 0.3, 0.2)
RECEIVER_PALM_GAP = 0.016


def _parked(mirror: float) -> str:
    x, y, z = RECEIVER_PARKED
    return _vec((x, mirror * y, z))


# the palm's centre behind the object's back face (m)
RECEIVER_PALM_OFFSET = gen3.BOTTLE_RADIUS + RECEIVER_PALM_GAP  # behind the bottle's axis (m)
# Heights on the bottle (from its centre): receivers take the free upper half above the SDH.
RECEIVER_FINGER_Z = (0.075, 0.07, 0.05, 0.03, 0.01)  # thumb, then index … little finger
RECEIVER_FINGER_RADIUS = 0.0085
RECEIVER_TOP_CLEARANCE = 0.005  # the highest finger stays this far under the object's top
# The fingertips end 28 mm before the axis of an object up to this half-depth (m); on a
# deeper one (a book held out edge first) they reach no further along its sides.
RECEIVER_MAX_REACH = 0.05


def palm_offset(held: HeldObject) -> float:
    """How far behind the object's axis the receiver's palm is (m)."""
    return held.half_depth + RECEIVER_PALM_GAP


def finger_heights(held: HeldObject) -> tuple[float, ...]:
    """Thumb, then index … little: the bottle's heights; on a shorter object the fingers
    close up (by a quarter at most, as a hand's can) and move down so that the thumb stays
    under its top, the lowest coming below the object's centre."""
    top = held.height / 2 - RECEIVER_TOP_CLEARANCE
    highest = max(RECEIVER_FINGER_Z)
    scale = max(0.75, min(1.0, top / highest))
    drop = max(0.0, highest * scale - top)
    return tuple(z * scale - drop for z in RECEIVER_FINGER_Z)


HAND_MODELS = ("capsules", "mesh")


def _receiver_mesh_hand(hand: str, held: HeldObject) -> tuple[str, str]:
    from sim.hand import hand_mjcf

    if held.shape != "cylinder":
        raise ValueError(f"the mesh hand wraps cylinders; the {held.name} is a {held.shape}")
    names = ("thumb", "finger1", "finger2", "finger3", "finger4")
    assets, geoms = hand_mjcf(
        hand,
        dict(zip(names, finger_heights(held), strict=True)),
        np.array([-palm_offset(held), 0.0]),
        held.half_width,
    )
    mirror = 1.0 if hand == "right" else -1.0
    return assets, (
        f'<body name="receiver_{hand}" mocap="true" pos="{_parked(mirror)}">{geoms}</body>'
    )


def _receiver_hand(hand: str, held: HeldObject) -> str:
    """A palm behind the object, the thumb along one side and four fingers along the other.

    In the palm frame x points away from the robot, so the fingers reach back (−x) along
    the object's sides toward the camera; the tip sites are what the detector must find.
    A right hand has its thumb on +y, a left hand (the mirror image) on −y. On a deep object
    (a book held out edge first) the fingers reach as far as on the bottle, not to its front.
    """
    mirror = 1.0 if hand == "right" else -1.0
    side = held.half_width + 0.011
    reach = min(held.half_depth, RECEIVER_MAX_REACH) + RECEIVER_PALM_GAP + 0.028
    fingers = []
    for index, z in enumerate(finger_heights(held)):
        name = "thumb" if index == 0 else f"finger{index}"
        y = mirror * (side if index == 0 else -side)
        fingers.append(
            f'<geom name="receiver_{hand}_{name}" type="capsule" '
            f'fromto="0 {y:.4f} {z} {-reach:.4f} {y * 0.97:.4f} {z}" size="{RECEIVER_FINGER_RADIUS}" material="skin"/>'
            f'<site name="receiver_{hand}_{name}_tip" pos="{-reach:.4f} {y * 0.97:.4f} {z}" '
            'size="0.006"/>'
        )
    drop = RECEIVER_FINGER_Z[0] - finger_heights(held)[0]  # the palm goes down with them
    return (
        f'<body name="receiver_{hand}" mocap="true" pos="{_parked(mirror)}">'
        f'<geom type="box" size="0.008 0.05 0.045" pos="0 0 {0.045 - drop:.4f}" material="skin"/>'
        f'<geom type="capsule" fromto="0.02 0 {-drop:.4f} 0.25 0 {-0.25 - drop:.4f}" size="0.04" '
        'material="sleeve"/>'
        f"{''.join(fingers)}</body>"
    )


def _held_body(held: HeldObject) -> str:
    """The held object as a free body named ``bottle`` (what the lab's code holds and
    welds), its geom ``bottle``; a mug's handle is a visual loop toward the robot."""
    if held.shape == "cylinder":
        geom = f'type="cylinder" size="{held.half_width} {held.height / 2}"'
    else:  # body x along the tool axis (depth), y across the fingers (width), z up
        geom = f'type="box" size="{held.half_depth} {held.half_width} {held.height / 2}"'
    handle = ""
    if held.handle:
        reach, low, high = held.half_depth + 0.022, -0.03, 0.025
        x0 = held.half_depth - 0.004
        handle = "".join(
            f'<geom type="capsule" fromto="{-a:.4f} 0 {z0:.4f} {-b:.4f} 0 {z1:.4f}" size="0.0055" '
            'material="bottle"/>'
            for a, z0, b, z1 in (
                (x0, high, reach, high),
                (reach, high, reach, low),
                (reach, low, x0, low),
            )
        )
    return (
        f'<body name="bottle" pos="0.6 0 0.45"><freejoint name="bottle"/>'
        f'<geom name="bottle" {geom} mass="{held.mass}" material="bottle" contype="1" '
        'conaffinity="2" condim="4" friction="0.9 0.01 0.001"/>'
        f"{handle}"
        f'<site name="bottle_top" pos="0 0 {held.height / 2}" size="0.005"/></body>'
    )


def lab_xml(
    appearance: Appearance | None = None,
    timestep: float = 0.001,
    hand_model: str = "capsules",
    held: str = DEFAULT_OBJECT,
) -> str:
    """The lab holding ``held`` (a name in common/objects.py's catalogue), the receiver's
    hands built around it as ``hand_model`` (``capsules`` or the human-shaped ``mesh``)."""
    look = appearance or Appearance()
    obj = held_object(held)
    if hand_model not in HAND_MODELS:
        raise ValueError(f"hand_model {hand_model!r} must be one of {HAND_MODELS}")
    if hand_model == "mesh":
        (right_assets, right_hand), (left_assets, left_hand) = (
            _receiver_mesh_hand("right", obj),
            _receiver_mesh_hand("left", obj),
        )
        hand_assets = right_assets + left_assets
    else:
        right_hand, left_hand = _receiver_hand("right", obj), _receiver_hand("left", obj)
        hand_assets = ""
    arm_open, arm_close = _arm_bodies()
    tilt = math.radians(CAMERA_TILT_DEG)
    camera_y_axis = (0.0, math.cos(tilt), math.sin(tilt))
    hand_base_mass = gen3.HAND_MASS - 6 * FINGER_LINK_MASS
    # The palm's centre of mass is placed so that palm and fingers, closed on the bottle,
    # have the mass and centre of mass the pinocchio model gives the hand (gen3.HAND_COM).
    palm_com_z = (
        gen3.HAND_MASS * gen3.HAND_COM[2] - 6 * FINGER_LINK_MASS * FINGER_COM_Z_GRASPED
    ) / hand_base_mass
    bottle = _held_body(obj)
    fingers = (
        _finger(1, -1.0, FINGER_1_3_Y, True)
        + _finger(2, 1.0, 0.0, False)
        + _finger(3, -1.0, -FINGER_1_3_Y, True)
    )
    return f"""<mujoco model="handover_lab">
  <compiler angle="radian" eulerseq="xyz" autolimits="true"/>
  <option timestep="{timestep}" integrator="implicitfast" cone="elliptic" impratio="5"/>
  <visual><global offwidth="1280" offheight="960"/><quality shadowsize="0"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="{look.light_diffuse * 0.5:.3f} {look.light_diffuse * 0.5:.3f} {look.light_diffuse * 0.5:.3f}"/></visual>
  <default>
    <geom contype="0" conaffinity="0"/>
    <default class="pad"><geom contype="2" conaffinity="1" condim="4" friction="1.0 0.01 0.001"
      rgba="0.1 0.1 0.1 1" solref="0.004 1" solimp="0.9 0.97 0.002"/></default>
  </default>
  <asset>
    <texture name="plain" type="2d" builtin="flat" rgb1="1 1 1" width="8" height="8"/>
    <texture name="checker" type="2d" builtin="checker" rgb1="1 1 1" rgb2="0.55 0.55 0.55" width="64" height="64"/>
    <texture name="speckle" type="2d" builtin="flat" rgb1="1 1 1" mark="random" random="0.25" markrgb="0.35 0.35 0.35" width="128" height="128"/>
    <texture name="gradient" type="2d" builtin="gradient" rgb1="1 1 1" rgb2="0.3 0.3 0.3" width="64" height="64"/>
    <texture name="stripes" type="2d" builtin="checker" rgb1="1 1 1" rgb2="0.45 0.45 0.45" width="8" height="256"/>
    <material name="arm" rgba="0.6 0.62 0.65 1"/>
    <material name="sdh" rgba="0.25 0.25 0.28 1"/>
    <material name="bottle" rgba="{_vec(look.bottle_rgb)} 1"/>
    <material name="skin" rgba="{_vec(look.skin_rgb)} 1"/>
    <material name="nail" rgba="{_vec(nail_rgb(look.skin_rgb))} 1" specular="0.6" shininess="0.7"/>
    {hand_assets}
    <material name="sleeve" rgba="{_vec(look.sleeve_rgb)} 1"/>
    <material name="background" rgba="{_vec(look.background_rgb)} 1" texrepeat="8 8"/>
    <material name="wall" rgba="{_vec(look.wall_rgb)} 1" texrepeat="6 4"/>
    <material name="occluder" rgba="{_vec(look.occluder_rgb)} 1"/>
  </asset>
  <worldbody>
    <light name="lamp" pos="0.6 0 2.0" dir="0 0 -1" diffuse="{look.light_diffuse} {look.light_diffuse} {look.light_diffuse}"/>
    <geom name="floor" type="plane" size="4 4 0.1" material="background" contype="2" conaffinity="1"/>
    <geom name="wall" type="box" size="0.05 2 1.5" pos="2.2 0 1.5" material="wall"/>
    <body name="occluder" mocap="true" pos="0 3 3"><geom name="occluder" type="box" size="{_vec(look.occluder_size)}" material="occluder"/></body>
    {arm_open}
      <body name="tool" pos="{_vec(gen3.TOOL_XYZ)}" euler="{_vec(gen3.TOOL_RPY)}">
        <inertial pos="0 0 {palm_com_z:.6f}" mass="{hand_base_mass}" diaginertia="{_vec(gen3.HAND_DIAGONAL)}"/>
        <site name="tool" size="0.005"/>
        <site name="grasp_centre_power" pos="{_vec(gen3.GRASP_CENTRES_TOOL["power"])}" size="0.004"/>
        <site name="grasp_centre_pinch" pos="{_vec(gen3.GRASP_CENTRES_TOOL["pinch"])}" size="0.004"/>
        <geom type="cylinder" size="0.05 0.045" pos="0 0 0.045" material="sdh"/>
        <camera name="wrist" pos="{_vec(CAMERA_POS_TOOL)}"
          xyaxes="-1 0 0 {_vec(camera_y_axis)}" fovy="{CAMERA_FOVY_DEG}"/>
        {fingers}
      </body>
    {arm_close}
    {bottle}
    {right_hand}
    {left_hand}
  </worldbody>
  <equality>
    <weld name="robot_grasp" body1="tool" body2="bottle" solref="0.004 1" solimp="0.95 0.99 0.001"/>
    <weld name="receiver_right_grasp" body1="receiver_right" body2="bottle" active="false" solref="0.004 1"/>
    <weld name="receiver_left_grasp" body1="receiver_left" body2="bottle" active="false" solref="0.004 1"/>
    <joint name="sdh_rotation_coupling" joint1="sdh_rotation_f3" joint2="sdh_rotation"/>
  </equality>
  <sensor>
    <!-- A wrist force/torque sensor at the flange (the tool frame's origin): what the hand,
         the fingers and what they hold load the arm with. -->
    <force name="wrist_force" site="tool"/>
    <torque name="wrist_torque" site="tool"/>
  </sensor>
  <actuator>
    {"".join(f'<position name="{j.name}" joint="{j.name}" kp="{kp}" kv="{kv}" forcerange="{-j.effort} {j.effort}"/>' for j, kp, kv in zip(gen3.JOINTS, ARM_KP, ARM_KV, strict=True))}
    {"".join(f'<position name="{name}" joint="{name}" kp="8" kv="0.3" forcerange="-4 4"/>' for name in SDH_JOINTS)}
  </actuator>
</mujoco>"""
