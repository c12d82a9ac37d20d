"""The fingertip_detector service end to end: recorded frames replayed through real Zenoh."""

import threading
import time

import cv2
import numpy as np
import pytest
import zenoh

from common import keys, schemas
from common.mcap_io import RecordingWriter
from tests.conftest import alive_tokens, query_json, wait_for

ROBOT = "gen3"
START_NS = 1_765_000_000_000_000_000
FRAME_NS = 250_000_000  # the session spans more than the 1 s that marks a restart
INTRINSICS = {"fx": 216.5, "fy": 216.5, "cx": 211.5, "cy": 119.5}


@pytest.fixture(scope="module")
def frames() -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(action, colour, depth): four frames of a hold in progress, two with no one there."""
    from sim.frames import FrameSource
    from sim.receiver import plan_trial, subject

    source = FrameSource()
    try:
        hold = plan_trial(subject("s04"), "hold", 0)
        idle = plan_trial(subject("s04"), "no-action", 0)
        out = [
            ("hold", f.colour, f.depth)
            for f in source.trial_frames(hold, [hold.onset_s + d for d in (0.1, 0.2, 0.3, 0.4)])
        ]
        out += [("no-action", f.colour, f.depth) for f in source.trial_frames(idle, [1.0, 1.5])]
    finally:
        source.close()
    return out


def _messages(index: int, colour: np.ndarray, depth: np.ndarray, jpeg: bytes | None = None):
    stamp = START_NS + index * FRAME_NS
    head = {"robot": ROBOT, "seq": index, "stamp_ns": stamp}
    height, width = depth.shape
    if jpeg is None:
        jpeg = cv2.imencode(".jpg", colour[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
    return stamp, [
        (
            "camera/info",
            schemas.CameraInfo(
                **head,
                width=width,
                height=height,
                depth_scale=0.001,
                frame="camera_color_optical",
                **INTRINSICS,
            ),
        ),
        (
            "camera/color",
            schemas.CompressedImage(**head, format="jpeg", width=width, height=height, data=jpeg),
        ),
        (
            "camera/depth",
            schemas.DepthImage(
                **head,
                width=width,
                height=height,
                encoding="16UC1",
                data=depth.astype("<u2").tobytes(),
            ),
        ),
    ]


def _collect(client: zenoh.Session, topic: str) -> tuple[list[schemas.Message], object]:
    got: list[schemas.Message] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            got.append(schemas.decode(sample.payload.to_bytes()))

    return got, client.declare_subscriber(keys.topic_key(ROBOT, topic), on_sample)


def _start_detector(spawn, router: str, client: zenoh.Session, *extra: str):
    proc = spawn("fingertip_detector", "--connect", router, *extra)
    wait_for(
        lambda: (
            alive_tokens(client, f"handover/{ROBOT}/alive/fingertip_detector") or not proc.alive()
        ),
        60,
    )
    assert proc.alive(), proc.output()
    return proc


def test_recorded_frames_replayed_give_fingertips_and_the_grasp(
    frames, router, client, spawn, tmp_path
) -> None:
    path = tmp_path / "frames.mcap"
    writer = RecordingWriter(path)
    # The intrinsics come ahead of the first frame, as a live camera's would: without them
    # a frame has no 3D fingertips, and callbacks on different keys may run in any order.
    _, first = _messages(0, frames[0][1], frames[0][2])
    info = first[0][1]
    writer.write(
        keys.topic_key(ROBOT, "camera/info"),
        schemas.encode(info),
        START_NS - FRAME_NS,
        schemas.zenoh_encoding(type(info)),
    )
    stamps = []
    for index, (_, colour, depth) in enumerate(frames):
        stamp, messages = _messages(index, colour, depth)
        stamps.append(stamp)
        for topic, message in messages:
            writer.write(
                keys.topic_key(ROBOT, topic),
                schemas.encode(message),
                stamp,
                schemas.zenoh_encoding(type(message)),
            )
    writer.close()
    got, subscriber = _collect(client, "fingertips")
    debug, debug_subscriber = _collect(client, "fingertips/debug")
    proc = _start_detector(spawn, router, client, "--debug-image")
    # Slow enough that every frame is processed before the next one arrives.
    replay = spawn("replay", str(path), "--connect", router, "--speed", "0.5")
    assert replay.popen.wait(60) == 0, replay.output()
    wait_for(lambda: len(got) >= len(frames), 20)
    by_stamp = {m.frame_stamp_ns: m for m in got}
    assert sorted(by_stamp) == stamps, proc.output()
    verdicts = [by_stamp[s].grasped for s in stamps]
    holds = [v for (action, _, _), v in zip(frames, verdicts, strict=True) if action == "hold"]
    assert sum(holds) >= 3, verdicts  # the hand around the bottle is seen on (nearly) every frame
    for (action, _, _), stamp in zip(frames, stamps, strict=True):
        message = by_stamp[stamp]
        assert message.stamp_ns == stamp and message.model == "ssd-light"
        assert len(message.points) == len(message.boxes)
        if action == "no-action":
            assert not message.grasped and message.boxes == []
        else:
            assert len(message.boxes) >= 3
            assert all(0 <= b[0] < b[2] <= 424 and 0 <= b[1] < b[3] <= 240 for b in message.boxes)
            assert {b[5] for b in message.boxes} <= {0, 1}
            assert np.isfinite(np.asarray(message.points)).all()
    wait_for(lambda: len(debug) >= len(frames), 10)
    image = cv2.imdecode(np.frombuffer(debug[0].data, np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == (240, 424, 3)
    status = query_json(client, f"handover/{ROBOT}/status/fingertip_detector")
    assert status is not None and status["frames"] == len(frames) and status["rejected"] == 0
    # The same session replayed again: a stream that starts over (seq 0, clock back) is
    # taken as new, not refused as going backwards.
    again = spawn("replay", str(path), "--connect", router, "--speed", "0.5")
    assert again.popen.wait(60) == 0, again.output()
    try:
        wait_for(lambda: len(got) >= 2 * len(frames), 20)
    except TimeoutError:
        status = query_json(client, f"handover/{ROBOT}/status/fingertip_detector")
        raise AssertionError(f"{len(got)} frames back; status {status}; {proc.output()}") from None
    assert [m.frame_stamp_ns for m in got[len(frames) :]] == stamps
    subscriber.undeclare()
    debug_subscriber.undeclare()
    assert proc.terminate() == 0


def test_bursts_keep_only_the_newest_frame_and_bad_frames_are_counted(
    frames, router, client, spawn
) -> None:
    got, subscriber = _collect(client, "fingertips")
    proc = _start_detector(spawn, router, client)
    publishers = {
        t: client.declare_publisher(
            keys.topic_key(ROBOT, t), congestion_control=zenoh.CongestionControl.BLOCK
        )
        for t in ("camera/info", "camera/color", "camera/depth")
    }
    _, colour, depth = frames[0]
    burst = 40
    for index in range(burst):
        for topic, message in _messages(index, colour, depth)[1]:
            publishers[topic].put(schemas.encode(message))
    wait_for(lambda: got and got[-1].frame_stamp_ns == START_NS + (burst - 1) * FRAME_NS, 20)
    time.sleep(0.5)
    published = [m.frame_stamp_ns for m in got]
    assert published == sorted(set(published))  # in order, never a frame twice
    assert len(published) < burst  # behind, it skipped to the newest frames
    status = query_json(client, f"handover/{ROBOT}/status/fingertip_detector")
    # Every frame is accounted for: processed, overtaken by a newer one, or (its colour and
    # depth delivered too far apart) never paired.
    assert status["frames"] + status["dropped_stale"] + status["unpaired"] / 2 == burst, status
    assert status["dropped_stale"] > 0

    # A frame whose JPEG is garbage, and one whose depth is not registered to it.
    def rejected(count: int) -> dict:
        found = query_json(client, f"handover/{ROBOT}/status/fingertip_detector")
        return found if found and found["rejected"] >= count else {}

    # One at a time: a bad frame overtaken by the next before it is looked at is only stale.
    _, bad = _messages(burst, colour, depth, jpeg=b"\xff\xd8not a jpeg")
    for topic, message in bad:
        publishers[topic].put(schemas.encode(message))
    wait_for(lambda: rejected(1), 10)
    _, small = _messages(burst + 1, colour, depth[:120, :212])
    publishers["camera/color"].put(schemas.encode(_messages(burst + 1, colour, depth)[1][1][1]))
    publishers["camera/depth"].put(schemas.encode(small[2][1]))
    status = wait_for(lambda: rejected(2), 10)
    assert status["rejected_by_reason"].get("undecodable") == 1
    assert status["rejected_by_reason"].get("invalid") == 1
    assert len(got) == len(published)  # neither bad frame produced fingertips
    assert proc.alive()
    subscriber.undeclare()
    assert proc.terminate() == 0
