"""The Gen3 camera's real path: RTSP through GStreamer, depth registered to colour.

``handover emulate gen3-vision`` serves the simulated world's wrist camera as the vision
module does (H.264 colour, GRAY16_LE depth from a sensor of its own beside the colour one,
gst-rtsp-server); ``robot_bridge --camera kortex`` reads it through GStreamer and registers
the depth back to colour: first in one process on known frames, then the whole pipeline,
whose pulls are released (at least one of three) and whose push is kept on what came
through RTSP.
"""

from pathlib import Path

import numpy as np
import pytest

from common.session import ZenohSettings, open_session
from services.robot_bridge.gst import RtspStream
from services.robot_bridge.registration import Pinhole, register_depth
from sim.gen3_vision import DEPTH_OFFSET_M, Gen3VisionEmulator
from tests.conftest import free_port, wait_for
from tools.experiment import run_trial
from tools.lab_client import Lab, wait_for_pipeline

COLOR = Pinhole(424, 240, 300.0, 300.0, 211.5, 119.5)


def test_colour_and_depth_come_through_rtsp_and_depth_registers_back() -> None:
    rgb = np.zeros((240, 424, 3), np.uint8)
    rgb[:, :200] = (200, 30, 30)
    depth = np.full((240, 424), 1000, np.uint16)
    depth[90:150, 170:250] = 500  # a square at 0.5 m before a wall at 1 m
    # Each call a new frame, as the world renders one (the same one is never sent twice).
    emulator = Gen3VisionEmulator(lambda: (rgb.copy(), depth), COLOR, (320, 180), port=0)
    got: dict[str, list[np.ndarray]] = {"color": [], "depth": []}
    bad: list[str] = []
    streams = [
        RtspStream(
            f"rtsp://127.0.0.1:{emulator.port}/{kind}",
            kind,
            lambda _stamp, frame, kind=kind: got[kind].append(frame),
            lambda _url, reason: bad.append(reason),
        )
        for kind in ("color", "depth")
    ]
    try:
        wait_for(lambda: len(got["color"]) >= 3 and len(got["depth"]) >= 3, 20)
    finally:
        for stream in streams:
            stream.close()
        emulator.close()
    assert bad == []
    color = got["color"][-1]
    assert color.shape == (240, 424, 3)
    assert np.abs(color.astype(int) - rgb).mean() < 6  # H.264, lossy
    served = got["depth"][-1]
    assert served.shape == (180, 320) and served.dtype == np.uint16
    assert np.array_equal(served, emulator.unregistered(depth))  # raw: not a value changed
    # The square, seen from 19.5 mm to the left, sits to the right of where colour has it.
    back = register_depth(served, emulator.depth, COLOR, np.eye(3), DEPTH_OFFSET_M)
    filled = back > 0
    assert filled.mean() > 0.9
    assert (np.abs(back.astype(int) - depth)[filled] <= 2).mean() > 0.97


def test_a_frame_handler_that_raises_is_reported_and_the_stream_goes_on() -> None:
    """A bug downstream of the stream (at 4f16678, the bridge's clock map raising on the
    camera's thread) is told to ``on_bad`` for that frame; the frames after it still come."""
    rgb, depth = np.zeros((240, 424, 3), np.uint8), np.full((240, 424), 1000, np.uint16)
    emulator = Gen3VisionEmulator(lambda: (rgb.copy(), depth), COLOR, (320, 180), port=0)
    handled: list[int] = []
    bad: list[str] = []

    def handler(stamp: int, _frame: np.ndarray) -> None:
        handled.append(stamp)
        if len(handled) <= 2:
            raise RuntimeError("deque mutated during iteration")

    stream = RtspStream(
        f"rtsp://127.0.0.1:{emulator.port}/color", "color", handler, lambda _u, r: bad.append(r)
    )
    try:
        wait_for(lambda: len(handled) >= 6, 20)
    finally:
        stream.close()
        emulator.close()
    assert len(bad) == 2 and all("handler failed" in reason for reason in bad), bad
    assert "deque mutated during iteration" in bad[0]


def test_a_stream_whose_start_fails_says_why_and_tries_again(monkeypatch) -> None:
    """Any error in a try of the pipeline (at 238d909, PyGObject's Gst.State seen half
    filled on the stream's thread) is told to ``on_bad``, and the stream starts again."""
    rgb, depth = np.zeros((240, 424, 3), np.uint8), np.full((240, 424), 1000, np.uint16)
    emulator = Gen3VisionEmulator(lambda: (rgb.copy(), depth), COLOR, (320, 180), port=0)
    Gst = emulator.Gst  # noqa: N806 (the binding's own name)
    real, tries = Gst.parse_launch, []

    def failing_once(description: str) -> object:
        tries.append(description)
        if len(tries) == 1:
            raise AttributeError("type object 'State' has no attribute 'PLAYING'")
        return real(description)

    monkeypatch.setattr(Gst, "parse_launch", failing_once)
    handled: list[int] = []
    bad: list[str] = []
    stream = RtspStream(
        f"rtsp://127.0.0.1:{emulator.port}/color",
        "color",
        lambda stamp, _frame: handled.append(stamp),
        lambda _u, r: bad.append(r),
    )
    try:
        wait_for(lambda: len(handled) >= 3, 20)
    finally:
        stream.close()
        emulator.close()
    assert len(tries) >= 2
    assert bad[0] == (
        "the stream failed: AttributeError(\"type object 'State' has no attribute 'PLAYING'\")"
    )


@pytest.mark.timeout(300)
def test_the_pipeline_releases_pulls_and_keeps_a_push_through_the_gen3s_camera(
    router: str, spawn, tmp_path: Path
) -> None:
    port = free_port()
    calibration = tmp_path / "calibration.json"
    # 15 frames a second: the encoder, the decoder and the registration on top of the whole
    # pipeline would leave the world's clock too far behind the host's on 2 cores.
    spawn("world", "--connect", router, "--camera-rate", "15")
    spawn(
        "emulate", "gen3-vision", "--connect", router, "--on", f"tcp:127.0.0.1:{port}",
        "--calibration", str(calibration),
    )  # fmt: skip
    wait_for(calibration.exists, 60)
    spawn(
        "robot_bridge", "--connect", router, "--arm", "sim", "--camera", "kortex",
        "--kortex-ip", "127.0.0.1", "--kortex-rtsp-port", str(port),
        "--kortex-calibration", str(calibration),
    )  # fmt: skip
    for name in ("gripper", "torque_classifier"):
        spawn(name, "--connect", router)
    spawn("fingertip_detector", "--grasp", "pinch", "--connect", router)
    spawn("fusion", "--policy", "fusion", "--connect", router)
    session = open_session(ZenohSettings(connect=[router], connect_timeout_s=20))
    lab = Lab(session, "gen3")
    try:
        wait_for_pipeline(lab, timeout_s=120)
        bridge = lab.status("robot_bridge") or {}
        pulls = [
            run_trial(lab, "fusion", "s03", "pull", i, "pinch", tmp_path / f"pull{i}.mcap")
            for i in range(3)
        ]
        push = run_trial(lab, "fusion", "s03", "push", 0, "pinch", tmp_path / "push.mcap")
        detector = lab.status("fingertip_detector") or {}
    finally:
        lab.close()
        session.close()
    assert bridge.get("camera") == "kortex" and bridge["frames"]["depth"] > 0, bridge
    assert detector.get("rejected_by_reason", {}).get("frame") is None, detector
    # On 2 cores the detector, behind H.264 decoding and the registration, skips frames:
    # a pull whose trigger has no fingertips frame within 50 ms is kept, never released
    # blind. At least one of three is released here; every release is a pull.
    taken = [pull for pull in pulls if pull["outcome"] == "taken" and pull["success"]]
    assert taken, pulls
    assert push["outcome"] == "kept" and not push["released"], push
