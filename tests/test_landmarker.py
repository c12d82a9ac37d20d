"""MediaPipe's hand landmarker as the fingertip detector: its boxes, frames, and the service."""

import threading
import time

import cv2
import numpy as np
import pytest
import zenoh

from common import keys, schemas
from services.fingertip_detector.landmarker import (
    MIN_BOX_SIDE_PX,
    LandmarkDetector,
    landmark_boxes,
)
from tests.conftest import alive_tokens, query_json, wait_for

ROBOT = "gen3"
START_NS = 1_765_000_000_000_000_000


def _hand(scale: float = 1.0) -> np.ndarray:
    """21 landmarks of an open hand (pixels): wrist, then four per digit, thumb first."""
    points = [(100.0, 200.0)]
    for digit, x in enumerate((60.0, 85.0, 100.0, 115.0, 130.0)):
        for joint in range(1, 5):
            points.append((x + (digit == 0) * -8.0 * joint, 200.0 - 20.0 * joint * scale))
    return np.array(points)


def test_the_five_tips_become_boxes_with_the_thumb_its_own_class() -> None:
    rows = landmark_boxes(_hand(), 0.9)
    assert rows.shape == (5, 6)
    assert rows[:, 5].tolist() == [1, 0, 0, 0, 0]
    assert (rows[:, 4] == 0.9).all()
    # The index tip is at (85, 120), its DIP joint 20 px below: the box is centred a third of
    # the way down, 18 px wide.
    x0, y0, x1, y1 = rows[1, :4]
    assert ((x0 + x1) / 2, (y0 + y1) / 2) == pytest.approx((85.0, 120.0 + 20 / 3))
    assert x1 - x0 == pytest.approx(18.0) and y1 - y0 == pytest.approx(18.0)


def test_boxes_scale_with_the_hand_and_never_vanish() -> None:
    big, small = landmark_boxes(_hand(2.0), 1.0), landmark_boxes(_hand(0.05), 1.0)
    assert big[1, 2] - big[1, 0] == pytest.approx(36.0)
    assert np.allclose(small[1:, 2] - small[1:, 0], MIN_BOX_SIDE_PX)  # the fingers' 1 px phalanges


@pytest.mark.parametrize("landmarks", [np.zeros((20, 2)), np.full((21, 2), np.nan)])
def test_landmarks_that_are_not_a_hand_are_refused(landmarks: np.ndarray) -> None:
    with pytest.raises(ValueError, match="21 finite landmarks"):
        landmark_boxes(landmarks, 1.0)


@pytest.fixture(scope="module")
def frames() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Colour and depth: nobody there, and the human-shaped hand approaching the bottle."""
    from sim.frames import FrameSource
    from sim.receiver import plan_trial, subject

    source = FrameSource(hand_model="mesh")
    try:
        idle = plan_trial(subject("s03"), "no-action", 0)
        hold = plan_trial(subject("s03"), "hold", 0)
        empty = next(source.trial_frames(idle, [1.0]))
        approach = next(source.trial_frames(hold, [hold.onset_s - 0.3]))
    finally:
        source.close()
    return {"empty": (empty.colour, empty.depth), "approach": (approach.colour, approach.depth)}


def test_mediapipe_finds_the_human_shaped_hand_and_nothing_where_nobody_is(frames) -> None:
    detector = LandmarkDetector()
    try:
        assert detector.name == "mediapipe-hands-full"
        assert detector(frames["empty"][0]).shape == (0, 6)
        rows = detector(frames["approach"][0])
        assert len(rows) == 5 and rows[:, 5].tolist().count(1) == 1
        assert (rows[:, 4] >= detector.score_threshold).all()
        with pytest.raises(ValueError, match="uint8 RGB"):
            detector(np.zeros((10, 10), np.uint8))
    finally:
        detector.close()


def _publish_frame(publishers, index: int, colour: np.ndarray, depth: np.ndarray) -> int:
    stamp = START_NS + index * 100_000_000
    head = {"robot": ROBOT, "seq": index, "stamp_ns": stamp}
    height, width = depth.shape
    jpeg = cv2.imencode(".jpg", colour[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
    publishers["camera/color"].put(
        schemas.encode(
            schemas.CompressedImage(**head, format="jpeg", width=width, height=height, data=jpeg)
        )
    )
    publishers["camera/depth"].put(
        schemas.encode(
            schemas.DepthImage(
                **head,
                width=width,
                height=height,
                encoding="16UC1",
                data=depth.astype("<u2").tobytes(),
            )
        )
    )
    return stamp


def test_the_service_runs_mediapipe_on_the_wire(frames, router, client, spawn) -> None:
    got: list[schemas.Message] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            got.append(schemas.decode(sample.payload.to_bytes()))

    subscriber = client.declare_subscriber(keys.topic_key(ROBOT, "fingertips"), on_sample)
    proc = spawn("fingertip_detector", "--connect", router, "--detector", "mediapipe")
    wait_for(
        lambda: (
            alive_tokens(client, f"handover/{ROBOT}/alive/fingertip_detector") or not proc.alive()
        ),
        60,
    )
    assert proc.alive(), proc.output()
    publishers = {
        t: client.declare_publisher(keys.topic_key(ROBOT, t))
        for t in ("camera/info", "camera/color", "camera/depth")
    }
    from sim.lab import Lab

    lab = Lab(camera_size=(424, 240))
    intrinsics = lab.intrinsics()
    lab.close()

    def publish_info() -> None:
        publishers["camera/info"].put(
            schemas.encode(
                schemas.CameraInfo(
                    robot=ROBOT,
                    seq=0,
                    stamp_ns=START_NS - 1,
                    width=424,
                    height=240,
                    fx=intrinsics.fx,
                    fy=intrinsics.fy,
                    cx=intrinsics.cx,
                    cy=intrinsics.cy,
                    depth_scale=0.001,
                    frame="camera_color_optical",
                )
            )
        )

    stamps: dict[str, int] = {}
    sent = 0
    for name in ("empty", "approach"):
        # Sent again (newer) until it is answered: a subscription may still be on its way
        # through the router when the service's liveliness token is seen.
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            publish_info()  # with every frame: the first may be lost the same way
            stamps[name] = _publish_frame(publishers, sent, *frames[name])
            sent += 1
            try:
                wait_for(lambda n=name: any(m.frame_stamp_ns == stamps[n] for m in got), 2)
                break
            except TimeoutError:
                continue
    by_stamp = {m.frame_stamp_ns: m for m in got}
    empty, approach = by_stamp[stamps["empty"]], by_stamp[stamps["approach"]]
    assert empty.model == approach.model == "mediapipe-hands-full"
    assert empty.boxes == [] and not empty.grasped
    assert len(approach.boxes) == 5 and [b[5] for b in approach.boxes].count(1) == 1
    assert len(approach.points) == 5 and not approach.grasped  # still on its way
    status = query_json(client, f"handover/{ROBOT}/status/fingertip_detector")
    assert status is not None and status["model"] == "mediapipe-hands-full"
    assert status["frames"] == len(got) and status["rejected"] == 0
    subscriber.undeclare()
    assert proc.terminate() == 0, proc.output()


def test_without_mediapipe_the_service_says_how_to_install_it(spawn, router, tmp_path) -> None:
    hidden = tmp_path / "hide" / "mediapipe"
    hidden.mkdir(parents=True)
    (hidden / "__init__.py").write_text("raise ImportError('mediapipe hidden by the test')\n")
    proc = spawn(
        "fingertip_detector",
        "--connect",
        router,
        "--detector",
        "mediapipe",
        env={"PYTHONPATH": str(hidden.parent)},
    )
    assert proc.popen.wait(60) == 2, proc.output()
    assert "scripts/setup --mediapipe" in proc.output()
