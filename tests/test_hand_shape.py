"""Receivers' hands that vary: size, fingers, grasp styles, gloves, and LAB.md's bumps."""

import numpy as np
import pytest

from services.fingertip_detector.grasp_rule import (
    FINGER,
    THUMB,
    fingertip_points,
    grasped,
    object_planes,
)
from sim.hand_shape import HandShape, apply_hand_shape, random_hand_shape


@pytest.fixture(scope="module")
def source():
    from sim.frames import FrameSource

    made = FrameSource()
    yield made
    made.close()


def _verdict(source, frame) -> bool:
    camera = source.lab.intrinsics()
    boxes = np.array(
        [[*t.box, 1.0, THUMB if t.name == "thumb" else FINGER] for t in frame.fingertips]
    ).reshape(-1, 6)
    points = fingertip_points(boxes, frame.depth, camera.fx, camera.fy, camera.cx, camera.cy)
    return grasped(points, boxes[:, 5].astype(int), object_planes("power"))


def test_the_default_shape_is_the_hand_as_built(source) -> None:
    import mujoco

    from sim.lab import Lab

    built = Lab()
    try:
        apply_hand_shape(source.lab, HandShape(scale=1.2, fingers_on=1))
        apply_hand_shape(source.lab, HandShape())
        for field in ("geom_size", "geom_pos", "site_pos"):
            assert np.allclose(getattr(source.lab.model, field), getattr(built.model, field))
        # A capsule is the same whichever way its axis points, and however it turns about it.
        for geom in range(built.model.ngeom):
            axes = []
            for model in (source.lab.model, built.model):
                matrix = np.zeros(9)
                mujoco.mju_quat2Mat(matrix, model.geom_quat[geom])
                axes.append(matrix.reshape(3, 3)[:, 2])
            assert abs(float(axes[0] @ axes[1])) == pytest.approx(1.0)
    finally:
        built.close()


def test_a_bigger_hand_has_thicker_longer_fingers_that_stay_on_the_object(source) -> None:
    model = source.lab.model
    index = model.geom("receiver_right_finger1").id
    site = model.site("receiver_right_finger1_tip").id
    apply_hand_shape(source.lab, HandShape())
    radius, tip = model.geom_size[index, 0], model.site_pos[site].copy()
    knuckle_y = model.geom_pos[index][1]
    apply_hand_shape(source.lab, HandShape(scale=1.2, thickness=1.1))
    assert model.geom_size[index, 0] == pytest.approx(radius * 1.32)
    assert model.site_pos[site][0] < tip[0]  # reaches further round toward the camera
    # The finger's surface stays on the object's side: its centre moves out by the growth.
    assert abs(model.geom_pos[index][1]) == pytest.approx(abs(knuckle_y) + 0.32 * radius, abs=2e-3)
    apply_hand_shape(source.lab, HandShape())


def test_grasp_styles_show_the_fingers_on_the_object_and_hide_the_rest(source) -> None:
    from sim.receiver import plan_trial, subject

    trial = plan_trial(subject("s01"), "hold", 0)
    seen = {}
    for fingers_on in (1, 2, 4):
        (frame,) = source.trial_frames(
            trial, [trial.onset_s + 0.3], hand_shape=HandShape(fingers_on=fingers_on)
        )
        fingers = sum(t.name == "finger" for t in frame.fingertips)
        thumbs = sum(t.name == "thumb" for t in frame.fingertips)
        assert thumbs == 1 and fingers <= fingers_on
        seen[fingers_on] = _verdict(source, frame)
    # LAB.md §6's rule needs the thumb and two fingertips: a thumb-and-index pinch is a
    # grasp it cannot see, by definition.
    assert seen == {1: False, 2: True, 4: True}


def test_a_bump_shows_no_more_than_its_two_fingertips_and_no_thumb(source) -> None:
    from sim.receiver import plan_trial, subject

    counts = set()
    for index in range(8):
        trial = plan_trial(subject("s02"), "bump", index)
        frames = source.trial_frames(trial, [trial.onset_s, trial.onset_s + 0.05])
        for frame in frames:
            assert all(t.name == "finger" for t in frame.fingertips)
            assert len(frame.fingertips) <= trial.bump_visible_fingers
            counts.add(trial.bump_visible_fingers)
            assert not _verdict(source, frame)
    assert counts <= {0, 1, 2} and len(counts) >= 2


def test_random_shapes_stay_in_their_ranges_and_gloves_leave_other_looks_alone() -> None:
    from sim.looks import GLOVES, random_appearance

    rng = np.random.default_rng(4)
    shapes = [random_hand_shape(rng) for _ in range(200)]
    assert all(0.8 <= s.scale <= 1.2 and 2 <= s.digits <= 5 for s in shapes)
    assert {s.fingers_on for s in shapes} == {1, 2, 3, 4}
    plain = [random_appearance(np.random.default_rng(9)) for _ in range(3)]
    unchanged = [random_appearance(np.random.default_rng(9), glove_share=0.0) for _ in range(3)]
    assert plain == unchanged  # no glove drawn, no draw made: the looks of before
    gloved = random_appearance(np.random.default_rng(9), glove_share=1.0)
    assert gloved.gloved and gloved.skin_texture in {texture for _, texture in GLOVES}
    assert gloved.bottle_rgb == plain[0].bottle_rgb


def test_the_world_gives_each_trial_its_own_look_and_hand_and_the_same_on_a_rerun(
    router, client, spawn
) -> None:
    from tests.conftest import alive_tokens, query_json, wait_for

    spawn("world", "--connect", router, "--camera", "none", "--looks", "random", "--vary-hands")
    wait_for(lambda: alive_tokens(client, "handover/gen3/alive/world"), 30)

    def trial(who: str) -> dict:
        assert query_json(client, "handover/gen3/sim/reset?grasp=power", timeout=5)["ok"]
        reply = query_json(client, f"handover/gen3/sim/trial?subject={who};action=hold", 5)
        assert reply["ok"], reply
        return reply

    first, again, other = trial("s01"), trial("s01"), trial("s02")
    assert first["look"] == again["look"] and first["hand_shape"] == again["hand_shape"]
    assert first["look"] != other["look"] and first["hand_shape"] != other["hand_shape"]
    assert 0.8 <= other["hand_shape"]["scale"] <= 1.2


def test_the_dataset_draws_objects_and_hands_and_keeps_a_validation_subject(tmp_path) -> None:
    import json

    from tools.fingertip_dataset import main

    arguments = ["--subjects", "d01,d08,d09", "--test-subjects", "d09", "--trials", "1"]
    arguments += ["--frames-per-trial", "1", "--jobs", "1", "--objects", "can,book"]
    assert main([*arguments, "--vary-hands", "--out", str(tmp_path)]) == 0
    listing = tmp_path / "ImageSets" / "Main"
    splits = {n: listing.joinpath(f"{n}.txt").read_text().split() for n in ("train", "val", "test")}
    assert all(name.startswith("d08") for name in splits["val"]) and len(splits["val"]) == 6
    records = [json.loads(line) for line in (tmp_path / "frames.jsonl").read_text().splitlines()]
    assert {r["object"] for r in records} <= {"can", "book"} and len(records) == 18
    assert all(r["hand_shape"] is not None for r in records)
    assert all(r["grasp"] == "pinch" for r in records if r["object"] == "book")


def test_a_second_dataset_folder_takes_other_trials(tmp_path) -> None:
    import json

    from tools.fingertip_dataset import main

    arguments = ["--subjects", "d01", "--test-subjects", "", "--val-subjects", "", "--jobs", "1"]
    arguments += ["--frames-per-trial", "1", "--trials", "2", "--first-trial", "5"]
    assert main([*arguments, "--out", str(tmp_path)]) == 0
    records = [json.loads(line) for line in (tmp_path / "frames.jsonl").read_text().splitlines()]
    assert sorted({r["trial"] for r in records}) == [5, 6]
    assert all(r["name"].split("_")[2] in ("005", "006") for r in records)
    train = (tmp_path / "ImageSets" / "Main" / "train.txt").read_text().split()
    assert len(train) == len(records) == 12
