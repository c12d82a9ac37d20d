"""Wrist-camera frames of receivers' trials with their fingertips annotated.

A frame is rendered (colour, registered depth, and a segmentation of which geometry each
pixel shows) at a time inside a trial, under a random :class:`~sim.scene.Appearance`. Each
fingertip of the receiver's hand gets a box the way an annotator would draw it: around the
visible skin of that finger near its tip, or no box when too little of it shows (hidden by
the bottle, the occluder, the hand itself, or out of the picture). The thumb is its own
class.
"""

from collections.abc import Iterator
from dataclasses import dataclass, field

import mujoco
import numpy as np

from sim.hand_shape import HandShape
from sim.lab import RECEIVER_TIP_NAMES, Lab
from sim.looks import apply_appearance, place_occluder, random_appearance, sensor_effects
from sim.receiver import Trial
from sim.scene import RECEIVER_FINGER_RADIUS, Appearance
from sim.trial import TrialRun

# A fingertip is boxed when this share of its tip's disc is seen, and marked truncated
# below FULLY_VISIBLE (or when it touches the picture's edge).
MIN_VISIBLE = 0.35
FULLY_VISIBLE = 0.7
TIP_REACH = 1.6  # the box covers the finger's pixels this many radii around the tip
MIN_BOX_PX = 4


@dataclass
class Fingertip:
    name: str  # "thumb" or "finger"
    box: tuple[float, float, float, float]  # x0, y0, x1, y1 pixels (exclusive right/bottom)
    truncated: bool
    point: tuple[float, float, float]  # the tip in the camera frame (m)


@dataclass
class Frame:
    colour: np.ndarray  # H × W × 3 uint8 RGB
    depth: np.ndarray  # H × W uint16 mm
    fingertips: list[Fingertip]
    tips_camera: np.ndarray  # all five tips, thumb first, camera frame (m); empty when away
    meta: dict[str, object] = field(default_factory=dict)


def frame_times(trial: Trial, count: int, rng: np.random.Generator) -> list[float]:
    """Trial times worth a picture: the approach and the act, or anywhere if nothing comes."""
    if trial.action == "no-action":
        low, high = 0.3, 4.0
    elif trial.action == "bump":
        low, high = trial.onset_s - 0.35, trial.onset_s + 0.35
    else:
        low, high = trial.onset_s - 0.6, trial.onset_s + 1.2
    return sorted(float(t) for t in rng.uniform(low, high, count))


class FrameSource:
    """Renders annotated frames from a :class:`Lab` with a camera."""

    def __init__(
        self,
        camera_size: tuple[int, int] = (424, 240),
        seed: int = 0,
        hand_model: str = "capsules",
        held: str = "bottle",
    ) -> None:
        self.lab = Lab(seed=seed, camera_size=camera_size, hand_model=hand_model, held=held)
        width, height = camera_size
        self._segmenter = mujoco.Renderer(self.lab.model, height, width)
        self._segmenter.enable_segmentation_rendering()
        self._finger_geoms = {
            hand: [self.lab.model.geom(f"receiver_{hand}_{name}").id for name in RECEIVER_TIP_NAMES]
            for hand in ("right", "left")
        }

    def close(self) -> None:
        self._segmenter.close()
        self.lab.close()

    def trial_frames(
        self,
        trial: Trial,
        times: list[float],
        grasp: str | None = None,
        rng: np.random.Generator | None = None,
        look: Appearance | None = None,
        hand_shape: HandShape | None = None,
        glove_share: float = 0.0,
    ) -> Iterator[Frame]:
        """Frames at the trial ``times`` (ascending); with ``rng``, each gets a random look.
        Without ``grasp``, the held object's first (the power grasp, but for a book);
        ``hand_shape`` shapes the receiver's hand (sim/hand_shape.py); ``glove_share`` of the
        random looks put a glove on it."""
        lab = self.lab
        grasp = grasp or lab.held.grasps[0]
        lab.reset(grasp=grasp, keep_clock=False)
        lab.hand = trial.hand  # not the hand of whichever trial this lab ran before
        if look is not None:
            apply_appearance(lab, look)
        run = TrialRun(lab, trial, hand_shape=hand_shape)
        for at in times:
            while run.t < at - 1e-9:
                run.tick()
            frame_look = look
            if rng is not None:
                frame_look = random_appearance(rng, glove_share=glove_share)
                apply_appearance(lab, frame_look)
            elif look is not None:
                place_occluder(lab, look)
            mujoco.mj_kinematics(lab.model, lab.data)
            mujoco.mj_camlight(lab.model, lab.data)
            colour, depth = lab.render()
            if rng is not None:
                colour = sensor_effects(colour, rng)
            tips = run.fingertips_camera()
            meta = {
                "subject": trial.subject,
                "action": trial.action,
                "grasp": grasp,
                "t": round(at, 4),
                "phase": run.phase(),
                "hand": lab.hand,
                "object": lab.held.name,
            }
            yield Frame(colour, depth, self.annotate(tips), tips, meta)

    def annotate(self, tips_camera: np.ndarray) -> list[Fingertip]:
        """Boxes around the fingertips that the camera sees now."""
        if len(tips_camera) == 0:
            return []
        lab = self.lab
        self._segmenter.update_scene(lab.data, "wrist")
        segmentation = self._segmenter.render()
        is_geom = segmentation[:, :, 1] == mujoco.mjtObj.mjOBJ_GEOM
        ids = np.where(is_geom, segmentation[:, :, 0], -1)
        intrinsics = lab.intrinsics()
        height, width = ids.shape
        rows, cols = np.mgrid[0:height, 0:width]
        out = []
        for index, (point, geom) in enumerate(
            zip(tips_camera, self._finger_geoms[lab.hand], strict=True)
        ):
            if point[2] <= 0.02:
                continue
            u = intrinsics.fx * point[0] / point[2] + intrinsics.cx
            v = intrinsics.fy * point[1] / point[2] + intrinsics.cy
            # The finger as it is now (a shaped hand's, sim/hand_shape.py), or as built.
            finger_radius = (
                float(lab.model.geom_size[geom, 0])
                if lab.model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_CAPSULE
                else RECEIVER_FINGER_RADIUS
            )
            radius = intrinsics.fy * finger_radius / point[2]
            reach = TIP_REACH * radius
            near = (cols - u) ** 2 + (rows - v) ** 2 <= reach**2
            mine = near & (ids == geom)
            visible = mine.sum() / (np.pi * radius**2)
            if visible < MIN_VISIBLE:
                continue
            ys, xs = np.nonzero(mine)
            box = (float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1))
            if min(box[2] - box[0], box[3] - box[1]) < MIN_BOX_PX:
                continue
            at_edge = box[0] <= 0 or box[1] <= 0 or box[2] >= width or box[3] >= height
            out.append(
                Fingertip(
                    "thumb" if index == 0 else "finger",
                    box,
                    bool(visible < FULLY_VISIBLE or at_edge),
                    (float(point[0]), float(point[1]), float(point[2])),
                )
            )
        return out
