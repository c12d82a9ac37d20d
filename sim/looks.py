"""Domain randomisation: how the lab looks, changed at run time without rebuilding it.

:func:`random_appearance` draws skin tone, sleeve, bottle, background, lighting and an
optional occluder; :func:`apply_appearance` writes them into a :class:`~sim.lab.Lab`'s
model (colours, textures, lights, the occluder's pose), which its renderer picks up at the
next frame. Sensor effects (noise, blur, exposure) act on the rendered image:
:func:`sensor_effects`.
"""

import dataclasses
import hashlib
import math

import cv2
import mujoco
import numpy as np

from sim.hand_shape import HandShape, random_hand_shape
from sim.lab import Lab
from sim.scene import LOOKS, TEXTURES, Appearance, nail_rgb

# Skin tones from light to dark (linear RGB of the rendered material).
SKIN_TONES = (
    (0.96, 0.80, 0.69),
    (0.92, 0.73, 0.60),
    (0.87, 0.68, 0.56),
    (0.78, 0.57, 0.44),
    (0.65, 0.45, 0.33),
    (0.55, 0.37, 0.26),
    (0.42, 0.27, 0.18),
    (0.30, 0.19, 0.13),
)
LAMP_HOME = np.array([0.6, 0.0, 2.0])
OCCLUDER_PARKED = np.array([0.0, 3.0, 3.0])


def _colour(rng: np.random.Generator) -> tuple[float, float, float]:
    return tuple(float(v) for v in rng.uniform(0.05, 0.95, 3))


def _texture(rng: np.random.Generator, plain_share: float) -> str:
    if rng.uniform() < plain_share:
        return "plain"
    return str(rng.choice(TEXTURES[1:]))


# Where hands vary (the dataset's --vary-hands, the world's): how often one wears a glove.
GLOVE_SHARE = 0.2
# Work and household gloves: blue and black nitrile, white cotton, grey knit, yellow rubber.
GLOVES = (
    ((0.25, 0.45, 0.85), "plain"),
    ((0.06, 0.06, 0.07), "plain"),
    ((0.92, 0.92, 0.9), "speckle"),
    ((0.45, 0.45, 0.47), "speckle"),
    ((0.95, 0.8, 0.15), "plain"),
)


def random_appearance(
    rng: np.random.Generator, occluder_share: float = 0.25, glove_share: float = 0.0
) -> Appearance:
    """A random look of the lab; the bottle stays whitish half of the time (LAB.md §3).
    With ``glove_share``, that share of hands wear a glove (drawn after everything else, so
    that without it the looks are those of before)."""
    skin = np.clip(
        np.array(SKIN_TONES[rng.integers(len(SKIN_TONES))]) + rng.normal(0, 0.03, 3), 0, 1
    )
    bottle = rng.uniform(0.8, 1.0, 3) if rng.uniform() < 0.5 else np.array(_colour(rng))
    occluder = None
    if rng.uniform() < occluder_share:
        occluder = (
            float(rng.uniform(-0.09, 0.09)),
            float(rng.uniform(-0.07, 0.07)),
            float(rng.uniform(0.07, 0.16)),
        )
    look = Appearance(
        skin_rgb=tuple(float(v) for v in skin),
        sleeve_rgb=_colour(rng),
        bottle_rgb=tuple(float(v) for v in bottle),
        background_rgb=_colour(rng),
        wall_rgb=_colour(rng),
        occluder_rgb=_colour(rng),
        bottle_texture=_texture(rng, 0.5),
        background_texture=_texture(rng, 0.4),
        wall_texture=_texture(rng, 0.4),
        sleeve_texture=_texture(rng, 0.6),
        occluder_texture=_texture(rng, 0.5),
        light_diffuse=float(rng.uniform(0.3, 1.2)),
        light_offset=tuple(float(v) for v in rng.uniform([-0.8, -0.8, -0.6], [0.8, 0.8, 0.6])),
        ambient=float(rng.uniform(0.15, 0.5)),
        occluder_pos=occluder,
        occluder_size=tuple(float(v) for v in rng.uniform(0.008, 0.035, 3)),
    )
    if glove_share > 0 and rng.uniform() < glove_share:
        colour, texture = GLOVES[int(rng.integers(len(GLOVES)))]
        tint = np.clip(np.array(colour) + rng.normal(0, 0.03, 3), 0, 1)
        look = dataclasses.replace(
            look, skin_rgb=tuple(float(v) for v in tint), skin_texture=texture, gloved=True
        )
    return look


def apply_appearance(lab: Lab, look: Appearance) -> None:
    """Dress ``lab`` as ``look`` says; takes effect at its next render."""
    m = lab.model
    texture_ids = {name: m.texture(name).id for name in TEXTURES}
    for name in LOOKS:
        material = m.material(name).id
        m.mat_rgba[material, :3] = getattr(look, f"{name}_rgb")
        texture = getattr(look, f"{name}_texture", "plain")
        m.mat_texid[material, mujoco.mjtTextureRole.mjTEXROLE_RGB] = texture_ids[texture]
    m.mat_rgba[m.material("nail").id, :3] = (
        look.skin_rgb if look.gloved else nail_rgb(look.skin_rgb)
    )
    lamp = m.light("lamp").id
    m.light_diffuse[lamp] = look.light_diffuse
    m.light_pos[lamp] = LAMP_HOME + np.asarray(look.light_offset)
    direction = np.array([0.6, 0.0, 0.45]) - m.light_pos[lamp]
    m.light_dir[lamp] = direction / np.linalg.norm(direction)
    m.vis.headlight.ambient[:] = look.ambient
    m.vis.headlight.diffuse[:] = look.light_diffuse * 0.5
    place_occluder(lab, look)


def place_occluder(lab: Lab, look: Appearance) -> None:
    """Put the occluder where ``look`` says, relative to the camera as it is now."""
    m, d = lab.model, lab.data
    body = m.body("occluder")
    mocap = m.body_mocapid[body.id]
    m.geom_size[m.geom("occluder").id] = look.occluder_size
    if look.occluder_pos is None:
        d.mocap_pos[mocap] = OCCLUDER_PARKED
        return
    position, rotation = lab.camera_pose()
    d.mocap_pos[mocap] = position + rotation @ np.asarray(look.occluder_pos)
    yaw = math.atan2(rotation[1, 2], rotation[0, 2])
    quat = np.zeros(4)
    mujoco.mju_euler2Quat(quat, np.array([0.3, 0.2, yaw]), "xyz")
    d.mocap_quat[mocap] = quat


def sensor_effects(colour: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """What a cheap RGB camera adds: exposure and white balance, blur, noise."""
    image = colour.astype(np.float32)
    gain = rng.uniform(0.7, 1.3) * rng.uniform(0.9, 1.1, 3)
    image = image * gain + rng.uniform(-20, 20)
    kind = rng.uniform()
    if kind < 0.25:
        size = int(rng.choice([3, 5]))
        image = cv2.GaussianBlur(image, (size, size), 0)
    elif kind < 0.4:
        length = int(rng.integers(3, 8))
        kernel = np.zeros((length, length), np.float32)
        kernel[length // 2, :] = 1.0 / length
        centre = (length / 2 - 0.5, length / 2 - 0.5)
        rotation = cv2.getRotationMatrix2D(centre, float(rng.uniform(0, 180)), 1.0)
        kernel = cv2.warpAffine(kernel, rotation, (length, length))
        image = cv2.filter2D(image, -1, kernel / max(kernel.sum(), 1e-6))
    image += rng.normal(0.0, rng.uniform(0.0, 6.0), image.shape).astype(np.float32)
    return np.clip(image, 0, 255).astype(np.uint8)


def trial_variation(
    seed: int, subject_id: str, action: str, index: int, looks: bool, hands: bool
) -> tuple[Appearance | None, HandShape | None]:
    """A trial's random look (``looks``; gloved now and then with ``hands``) and hand shape
    (``hands``), from its subject, act and index: a trial run again looks the same."""
    if not (looks or hands):
        return None, None
    digest = hashlib.sha256(f"{seed}:{subject_id}:{action}:{index}".encode()).digest()
    rng = np.random.default_rng(int.from_bytes(digest[:8], "little"))
    look = None
    if looks:
        look = random_appearance(rng, occluder_share=0.0, glove_share=GLOVE_SHARE if hands else 0.0)
    return look, random_hand_shape(rng) if hands else None
