"""The pipeline with a world that runs at half real time, as one short of CPU does.

The whole pipeline on 2 cores leaves the simulated world below real time. Its stamps fall
behind the wall clock, by a median 0.3 to 2.6 s within a trial as measured here, and its
acts take longer in our time. Such a world is slow, not late: fusion must still release on
a pull and keep a push, and the experiment must time each trial on the world's clock.
``--speed 0.5`` makes the world that slow on purpose, whatever the CPU has to spare.
"""

from pathlib import Path

import pytest

from common.session import ZenohSettings, open_session
from tools.experiment import run_trial
from tools.lab_client import Lab, wait_for_pipeline


@pytest.mark.timeout(300)
def test_a_world_at_half_real_time_is_released_on_a_pull_and_kept_on_a_push(
    router: str, spawn, tmp_path: Path
) -> None:
    world = spawn("world", "--speed", "0.5", "--connect", router)
    for name in ("robot_bridge", "gripper", "torque_classifier"):
        spawn(name, "--connect", router)
    spawn("fingertip_detector", "--grasp", "pinch", "--connect", router)
    spawn("fusion", "--policy", "fusion", "--connect", router)
    session = open_session(ZenohSettings(connect=[router], connect_timeout_s=20))
    lab = Lab(session, "gen3")
    try:
        wait_for_pipeline(lab, timeout_s=120)
        pull = run_trial(lab, "fusion", "s03", "pull", 0, "pinch", tmp_path / "pull.mcap")
        push = run_trial(lab, "fusion", "s03", "push", 0, "pinch", tmp_path / "push.mcap")
        speed = (lab.status("world") or {}).get("real_time_factor")
    finally:
        lab.close()
        session.close()
    assert speed is not None and 0.4 < speed < 0.55, (speed, world.output()[-2000:])
    assert pull["outcome"] == "taken" and pull["success"], pull
    # On the robot's clock, the world's own: this pull is decided on the classifier's full
    # window (about 1 s) at any speed; on the wall clock it would be twice that.
    assert pull["latency_ms"] < 1500, pull
    assert "late" not in pull["reason"], pull
    assert push["outcome"] == "kept" and not push["released"], push
