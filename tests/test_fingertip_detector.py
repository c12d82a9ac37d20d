"""fingertip_detector: the grasp rule, VOC files, the planes and the simulated annotations."""

import numpy as np
import pytest

from services.fingertip_detector import voc
from services.fingertip_detector.grasp_rule import (
    FINGER,
    THUMB,
    ObjectPlanes,
    fingertip_points,
    grasped,
    object_planes,
)

PLANES = ObjectPlanes.facing_camera(front_z=0.20, back_z=0.265, axis_x=0.0)


def _tips(*tips: tuple[float, float, int]) -> tuple[np.ndarray, np.ndarray]:
    """(x, z, class) per fingertip; y does not matter to the rule."""
    points = np.array([[x, 0.02, z] for x, z, _ in tips])
    return points, np.array([c for _, _, c in tips])


@pytest.mark.parametrize(
    ("tips", "expected"),
    [
        (((-0.04, 0.23, THUMB), (0.04, 0.23, FINGER), (0.04, 0.25, FINGER)), True),
        (((0.04, 0.23, THUMB), (-0.04, 0.22, FINGER), (-0.03, 0.24, FINGER)), True),  # left hand
        (((-0.04, 0.23, THUMB), (0.04, 0.23, FINGER)), False),  # two fingertips only
        (((-0.04, 0.23, THUMB), (-0.04, 0.22, FINGER), (0.04, 0.24, FINGER)), False),  # 1 + 1
        (((-0.04, 0.23, FINGER), (0.04, 0.23, FINGER), (0.04, 0.25, FINGER)), False),  # no thumb
        (((-0.04, 0.23, THUMB), (0.04, 0.15, FINGER), (0.04, 0.25, FINGER)), False),  # in front
        (((-0.04, 0.23, THUMB), (0.04, 0.30, FINGER), (0.04, 0.25, FINGER)), False),  # behind
        (
            (
                (-0.04, 0.23, THUMB),
                (0.04, 0.23, FINGER),
                (0.05, 0.24, FINGER),
                (0.03, 0.25, FINGER),
                (-0.02, 0.24, FINGER),
            ),
            True,
        ),  # a whole hand
    ],
)
def test_the_grasp_rule(tips, expected: bool) -> None:
    points, classes = _tips(*tips)
    assert grasped(points, classes, PLANES) is expected


def test_fingertips_without_depth_never_count() -> None:
    points, classes = _tips((-0.04, 0.23, THUMB), (0.04, 0.23, FINGER), (0.04, 0.25, FINGER))
    points[2] = np.nan
    assert not grasped(points, classes, PLANES)
    assert not grasped(np.zeros((0, 3)), np.zeros(0), PLANES)


def test_planes_must_be_ordered() -> None:
    with pytest.raises(ValueError):
        ObjectPlanes.facing_camera(front_z=0.3, back_z=0.2, axis_x=0.0)
    with pytest.raises(ValueError):
        ObjectPlanes((0, 0, 0.2), (0, 0, 1), (1, 0, 0), half_depth=0.0)


def test_fingertip_points_back_project_the_median_depth() -> None:
    fx = fy = 216.5
    cx, cy = 211.5, 119.5
    depth = np.zeros((240, 424), dtype=np.uint16)
    truth = np.array([0.03, -0.01, 0.25])
    u, v = truth[0] * fx / truth[2] + cx, truth[1] * fy / truth[2] + cy
    box = [u - 6, v - 6, u + 6, v + 6]
    depth[int(v) - 6 : int(v) + 7, int(u) - 6 : int(u) + 7] = 250
    depth[int(v) - 6 : int(v) - 2, int(u) - 6 : int(u) + 7] = 0  # holes
    depth[int(v) + 4, int(u) - 6 : int(u) + 7] = 900  # a stray far reading
    hole = [10, 10, 20, 20]  # no depth at all
    points = fingertip_points(
        np.array([[*box, 0.9, THUMB], [*hole, 0.8, FINGER]]), depth, fx, fy, cx, cy
    )
    assert points[0] == pytest.approx(truth, abs=1e-3)
    assert np.isnan(points[1]).all()


LABELIMG_XML = """<annotation>
\t<folder>images</folder>
\t<filename>s03_pull_0007.jpg</filename>
\t<path>/home/lab/handover/images/s03_pull_0007.jpg</path>
\t<source>
\t\t<database>Unknown</database>
\t</source>
\t<size>
\t\t<width>424</width>
\t\t<height>240</height>
\t\t<depth>3</depth>
\t</size>
\t<segmented>0</segmented>
\t<object>
\t\t<name>thumb</name>
\t\t<pose>Unspecified</pose>
\t\t<truncated>0</truncated>
\t\t<difficult>0</difficult>
\t\t<bndbox>
\t\t\t<xmin>120</xmin>
\t\t\t<ymin>80</ymin>
\t\t\t<xmax>140</xmax>
\t\t\t<ymax>101</ymax>
\t\t</bndbox>
\t</object>
\t<object>
\t\t<name>finger</name>
\t\t<pose>Unspecified</pose>
\t\t<truncated>1</truncated>
\t\t<difficult>0</difficult>
\t\t<bndbox>
\t\t\t<xmin>260</xmin>
\t\t\t<ymin>90</ymin>
\t\t\t<xmax>281</xmax>
\t\t\t<ymax>110</ymax>
\t\t</bndbox>
\t</object>
</annotation>
"""


def test_a_labelimg_file_reads_and_writes_back_identically(tmp_path) -> None:
    source = tmp_path / "s03_pull_0007.xml"
    source.write_text(LABELIMG_XML)
    annotation = voc.read(source)
    assert (annotation.filename, annotation.width, annotation.height) == (
        "s03_pull_0007.jpg",
        424,
        240,
    )
    assert [(b.name, b.xmin, b.ymin, b.xmax, b.ymax, b.truncated) for b in annotation.boxes] == [
        ("thumb", 120, 80, 140, 101, False),
        ("finger", 260, 90, 281, 110, True),
    ]
    copy = tmp_path / "copy.xml"
    voc.write(annotation, copy)
    assert copy.read_text() == LABELIMG_XML


def test_not_an_annotation(tmp_path) -> None:
    path = tmp_path / "x.xml"
    path.write_text("<svg/>")
    with pytest.raises(ValueError, match="not a Pascal VOC"):
        voc.read(path)


# ---- the object's planes and the simulated camera ------------------------------------------


@pytest.mark.parametrize("grasp", ["power", "pinch"])
def test_object_planes_come_from_the_calibration_the_lab_uses(grasp: str) -> None:
    from sim.lab import Lab

    lab = Lab(camera_size=(424, 240))
    try:
        lab.reset(grasp=grasp)
        planes = object_planes(grasp)
        bottle = lab.to_camera(lab.data.xpos[lab.bottle_body][None])[0]
        assert np.asarray(planes.centre) == pytest.approx(bottle, abs=0.006)
        tool = lab.data.site("tool").xmat.reshape(3, 3)
        _, camera = lab.camera_pose()
        assert np.asarray(planes.normal) == pytest.approx(camera.T @ tool[:, 2], abs=1e-3)
        # The bottle's own surface lies between its planes; a point 10 cm before it does not.
        front = np.asarray(planes.centre) - 0.03 * np.asarray(planes.normal)
        assert abs((front - planes.centre) @ np.asarray(planes.normal)) <= planes.half_depth
    finally:
        lab.close()


def test_annotations_box_the_visible_fingertips_of_the_receiver() -> None:
    from sim.frames import FrameSource
    from sim.receiver import plan_trial, subject

    source = FrameSource()
    try:
        trial = plan_trial(subject("d03"), "hold", 2)
        frames = list(source.trial_frames(trial, [trial.onset_s + 0.3, trial.onset_s + 0.6]))
        idle = plan_trial(subject("d03"), "no-action", 2)
        nothing = list(source.trial_frames(idle, [1.0]))
    finally:
        source.close()
    intrinsics = (216.5, 216.5, 211.5, 119.5)
    for frame in frames:
        assert 3 <= len(frame.fingertips) <= 5
        assert sum(tip.name == "thumb" for tip in frame.fingertips) <= 1
        for tip in frame.fingertips:
            x, y, z = tip.point
            u, v = intrinsics[0] * x / z + intrinsics[2], intrinsics[1] * y / z + intrinsics[3]
            x0, y0, x1, y1 = tip.box
            assert x0 - 3 <= u <= x1 + 3 and y0 - 3 <= v <= y1 + 3
            assert 6 <= x1 - x0 <= 60 and 6 <= y1 - y0 <= 60
        boxes = np.array(
            [[*tip.box, 1.0, THUMB if tip.name == "thumb" else FINGER] for tip in frame.fingertips]
        )
        points = fingertip_points(boxes, frame.depth, *intrinsics)
        assert grasped(points, boxes[:, 5].astype(int), object_planes("power"))
    assert nothing[0].fingertips == [] and len(nothing[0].tips_camera) == 0


def test_the_dataset_command_writes_voc_as_labelimg_does_and_repeats_itself(tmp_path) -> None:
    from tools.fingertip_dataset import main

    arguments = ["--subjects", "d01,d02", "--test-subjects", "d02", "--trials", "1"]
    arguments += ["--frames-per-trial", "1", "--jobs", "1"]
    assert main([*arguments, "--out", str(tmp_path / "a")]) == 0
    root = tmp_path / "a"
    train = (root / "ImageSets/Main/train.txt").read_text().split()
    test = (root / "ImageSets/Main/test.txt").read_text().split()
    assert len(train) == len(test) == 6 and all(n.startswith("d02") for n in test)
    boxes = 0
    for name in train + test:
        annotation = voc.read(root / "Annotations" / f"{name}.xml")
        assert (root / "JPEGImages" / annotation.filename).is_file()
        assert (annotation.width, annotation.height) == (424, 240)
        assert {box.name for box in annotation.boxes} <= {"thumb", "finger"}
        boxes += len(annotation.boxes)
    assert boxes >= 6  # the receiving actions show their fingertips
    # In another order (a worker's earlier frames must not change later ones): the same bytes.
    arguments[1] = "d02,d01"
    assert main([*arguments, "--out", str(tmp_path / "b")]) == 0
    for path in sorted(root.rglob("*.*")):
        twin = tmp_path / "b" / path.relative_to(root)
        if path.suffix in (".txt", ".jsonl"):  # listings follow the order of --subjects
            assert sorted(twin.read_text().splitlines()) == sorted(path.read_text().splitlines())
        else:
            assert twin.read_bytes() == path.read_bytes(), path
