"""The secure profile: a TLS router with logins and access control, real world and gripper.

An intruder logged in as a less trusted service (the torque classifier's stolen password)
puts a release decision and a release command: the router drops both, so the gripper never
even sees them. The operator, who may command grasps, cannot publish a decision, so its
release is refused by the gripper. Fusion's identity releases.
"""

import time
from pathlib import Path

import pytest

from common import keys, schemas
from common.session import ZenohSettings, open_session
from tests.conftest import alive_tokens, free_port, query_json, wait_for, wait_listening
from tests.test_gripper import _command, _release_decision
from tools.secure import write_profile

pytestmark = pytest.mark.timeout(180)


def _session(profile: Path, identity: str, timeout_s: float = 20.0):
    return open_session(
        ZenohSettings(config_file=str(profile / f"{identity}.json5"), connect_timeout_s=timeout_s)
    )


def test_only_fusion_releases_through_the_secure_router(spawn, tmp_path: Path) -> None:
    port = free_port()
    profile = tmp_path / "secure"
    write_profile(profile, f"tls/127.0.0.1:{port}", f"tls/localhost:{port}")
    wait_listening(spawn("router", "--zenoh-config", str(profile / "router.json5")), port)
    spawn("world", "--zenoh-config", str(profile / "world.json5"), "--camera", "none")
    gripper = spawn("gripper", "--zenoh-config", str(profile / "gripper.json5"))
    operator = _session(profile, "operator")
    intruder = _session(profile, "torque_classifier")
    fusion = _session(profile, "fusion")
    try:
        wait_for(lambda: alive_tokens(operator, "handover/gen3/alive/gripper"), 30)
        wait_for(lambda: alive_tokens(operator, "handover/gen3/alive/world"), 30)
        assert query_json(operator, "handover/gen3/sim/reset?grasp=pinch", timeout=5)["ok"]
        states: list[schemas.GripperState] = []
        subscriber = operator.declare_subscriber(
            "handover/gen3/gripper/state",
            lambda s: states.append(schemas.decode(s.payload.to_bytes())),
        )
        command_key = keys.topic_key("gen3", "gripper/command")
        decision_key = keys.topic_key("gen3", "decision")
        operator.put(command_key, _command(0, "grasp_pinch", -1, "operator"))
        wait_for(lambda: states and states[-1].grasp == "pinch" and states[-1].holding, 15)
        trial = query_json(operator, "handover/gen3/sim/trial?subject=s05;action=pull;index=1", 5)
        assert trial["ok"], trial
        wait_for(lambda: query_json(operator, "handover/gen3/sim/result")["phase"] == "acting", 10)
        time.sleep(0.5)

        intruder.put(decision_key, _release_decision(41))
        time.sleep(0.1)
        intruder.put(command_key, _command(1, "release", 41, "intruder"))
        time.sleep(0.5)
        status = query_json(operator, "handover/gen3/status/gripper")
        # Dropped at the router: had the command arrived, the gripper would count a refusal.
        assert status["rejected"] == 0 and len(status["executed"]) == 1, status
        assert query_json(operator, "handover/gen3/sim/result")["object"] == "robot"

        operator.put(decision_key, _release_decision(42))  # dropped: the operator may not decide
        time.sleep(0.1)
        operator.put(command_key, _command(2, "release", 42, "operator"))
        wait_for(lambda: query_json(operator, "handover/gen3/status/gripper")["rejected"] == 1, 5)
        assert query_json(operator, "handover/gen3/sim/result")["object"] == "robot"

        fusion.put(decision_key, _release_decision(43))
        time.sleep(0.2)
        fusion.put(command_key, _command(3, "release", 43, "fusion"))
        wait_for(lambda: query_json(operator, "handover/gen3/sim/result")["object"] == "human", 5)
        executed = query_json(operator, "handover/gen3/status/gripper")["executed"]
        assert [(e["command"], e["decision_seq"]) for e in executed] == [
            ("grasp_pinch", -1),
            ("release", 43),
        ]
        subscriber.undeclare()
    finally:
        for session in (operator, intruder, fusion):
            session.close()
    assert gripper.terminate(10) == 0


def test_the_secure_router_refuses_unknown_and_wrong_logins(spawn, tmp_path: Path) -> None:
    port = free_port()
    profile = tmp_path / "secure"
    write_profile(profile, f"tls/127.0.0.1:{port}", f"tls/localhost:{port}")
    wait_listening(spawn("router", "--zenoh-config", str(profile / "router.json5")), port)
    _session(profile, "monitor").close()  # the right password logs in
    wrong = profile / "wrong.json5"
    wrong.write_text(
        (profile / "monitor.json5").read_text().replace('"password": "', '"password": "x')
    )
    with pytest.raises(ConnectionError):
        _session(profile, "wrong", timeout_s=3)
    anonymous = profile / "anonymous.json5"
    anonymous.write_text(
        (profile / "monitor.json5").read_text().replace('"user": "monitor"', '"user": "nobody"')
    )
    with pytest.raises(ConnectionError):
        _session(profile, "anonymous", timeout_s=3)
    plain = ZenohSettings(connect=[f"tcp/127.0.0.1:{port}"], connect_timeout_s=3)
    with pytest.raises(ConnectionError):
        open_session(plain)  # not TLS at all
