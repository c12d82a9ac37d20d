"""The fusion service over real Zenoh: decisions, commands, fail-safes, replay determinism."""

import time
from pathlib import Path

import msgspec
import pytest
import zenoh

from common import keys, schemas, vocabulary
from common.mcap_io import RecordingWriter
from tests.conftest import query_json, recorded_gripper_stamps, wait_for

ROBOT = "gen3"
MS = 1_000_000
ALL = ("robot_bridge", "gripper", "torque_classifier", "fingertip_detector")


def scripted_handover(
    base_ns: int, action: str = "pull", camera_offset_ms: float = 0.0
) -> list[tuple[int, str, bytes]]:
    """A receiver's act as the pipeline would publish it: (offset ns, key, payload).

    ``camera_offset_ms`` sets the camera host's clock that far off the robot's.
    """
    out: list[tuple[int, str, bytes]] = []
    seqs: dict[str, int] = {}

    def put(offset_ms: float, topic: str, message_type: type, **fields: object) -> None:
        seq = seqs.get(topic, 0)
        seqs[topic] = seq + 1
        stamp = base_ns + round(offset_ms * MS)
        message = message_type(stamp_ns=stamp, seq=seq, robot=ROBOT, **fields)
        out.append((round(offset_ms * MS), keys.topic_key(ROBOT, topic), schemas.encode(message)))

    for i in range(100):  # 2 s of gripper state at 50 Hz, holding a pinch
        put(
            i * 20,
            "gripper/state",
            schemas.GripperState,
            joints=[0.0] * 7,
            grasp="pinch",
            holding=True,
        )
    for i in range(80):  # joint states at 40 Hz
        put(
            i * 25 + 1,
            "joint_states",
            schemas.JointState,
            name=list(schemas.JOINT_NAMES),
            position=[0.0] * 7,
            velocity=[0.0] * 7,
            effort=[0.5] * 7,
        )
    for i in range(60):  # fingertip frames at 30 Hz, published 20 ms after their stamp
        stamp_ms = i * 33.3
        grasped = stamp_ms >= 1000
        tips = 4 if grasped else 0
        seq = seqs.get("fingertips", 0)
        seqs["fingertips"] = seq + 1
        camera_stamp = base_ns + round((stamp_ms + camera_offset_ms) * MS)
        frame = schemas.FingertipDetections(
            stamp_ns=camera_stamp,
            seq=seq,
            robot=ROBOT,
            frame_stamp_ns=camera_stamp,
            boxes=[[5.0, 5.0, 9.0, 9.0, 0.9, float(j == 0)] for j in range(tips)],
            points=[[0.0, 0.0, 0.3]] * tips,
            grasped=grasped,
            model="ssd-light",
        )
        out.append(
            (
                round((stamp_ms + 20) * MS),
                keys.topic_key(ROBOT, "fingertips"),
                schemas.encode(frame),
            )
        )
    probs = {label: 0.002 for label in vocabulary.ACTION_LABELS}
    probs[action] = 1 - 0.002 * 5
    put(
        1301,
        "action",
        schemas.ActionEstimate,
        onset_ns=base_ns + 1101 * MS,
        window_end_ns=base_ns + 1301 * MS,
        label=action,
        probs=probs,
        complete=False,
        model="fcn-early",
        latency_ms=1.0,
    )
    out.sort(key=lambda entry: entry[0])
    return out


def publish(session: zenoh.Session, script: list[tuple[int, str, bytes]]) -> None:
    publishers = {}
    started = time.monotonic_ns()
    for offset, key, payload in script:
        if key not in publishers:
            publishers[key] = session.declare_publisher(key)
        delay = (started + offset - time.monotonic_ns()) / 1e9
        if delay > 0:
            time.sleep(delay)
        publishers[key].put(payload)
    for publisher in publishers.values():
        publisher.undeclare()


class Listener:
    def __init__(self, session: zenoh.Session) -> None:
        self.decisions: list[schemas.ReleaseDecision] = []
        self.commands: list[schemas.GripperCommand] = []
        self._subs = [
            session.declare_subscriber(keys.topic_key(ROBOT, "decision"), self._on_decision),
            session.declare_subscriber(keys.topic_key(ROBOT, "gripper/command"), self._on_command),
        ]

    def _on_decision(self, sample: zenoh.Sample) -> None:
        self.decisions.append(schemas.decode(sample.payload.to_bytes(), schemas.ReleaseDecision))

    def _on_command(self, sample: zenoh.Sample) -> None:
        self.commands.append(schemas.decode(sample.payload.to_bytes(), schemas.GripperCommand))

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


def start_fusion(spawn, router: str, client: zenoh.Session, *extra: str):
    proc = spawn("fusion", "--connect", router, "--robot", ROBOT, *extra)
    wait_for(lambda: query_json(client, keys.status_key(ROBOT, "fusion")), 30)
    return proc


def tokens(client: zenoh.Session, services: tuple[str, ...]) -> list:
    return [client.liveliness().declare_token(keys.alive_key(ROBOT, s)) for s in services]


def test_a_release_is_published_with_a_command_naming_it(router, client, spawn) -> None:
    proc = start_fusion(spawn, router, client, "--policy", "fusion")
    live = tokens(client, ALL)
    listener = Listener(client)
    time.sleep(0.3)
    publish(client, scripted_handover(time.time_ns()))
    wait_for(lambda: listener.commands, 5)
    [decision] = [d for d in listener.decisions if d.release]
    assert decision.policy == "fusion" and decision.action == "pull" and decision.grasped
    assert decision.reason.startswith("release: action pull") and decision.handover == 1
    assert set(decision.evidence_stamps) >= {"action", "fingertips", "joint_states"}
    [command] = listener.commands
    assert command.command == "release" and command.decision_seq == decision.seq
    assert command.issuer == "fusion/fusion"
    status = query_json(client, keys.status_key(ROBOT, "fusion"))
    assert status["state"][ROBOT] == "released" and status["decisions"][ROBOT]["release"] == 1
    listener.close()
    for token in live:
        token.undeclare()
    started = time.monotonic()
    assert proc.terminate(5) == 0 and time.monotonic() - started < 2.5


def test_without_the_detector_alive_it_keeps_and_says_why(router, client, spawn) -> None:
    start_fusion(spawn, router, client, "--policy", "fusion")
    live = tokens(client, ("robot_bridge", "gripper", "torque_classifier"))
    listener = Listener(client)
    time.sleep(0.3)
    publish(client, scripted_handover(time.time_ns()))
    wait_for(lambda: listener.decisions, 5)
    time.sleep(0.3)
    assert not listener.commands and not any(d.release for d in listener.decisions)
    assert "not alive: fingertip_detector" in listener.decisions[0].reason
    for token in live:
        token.undeclare()


def test_a_push_guard_on_a_wrist_sensor_that_sends_nothing_keeps_and_says_why(
    router, client, spawn
) -> None:
    start_fusion(spawn, router, client, "--policy", "fusion", "--push-guard-source", "wrench")
    live = tokens(client, ALL)
    listener = Listener(client)
    time.sleep(0.3)
    publish(client, scripted_handover(time.time_ns()))  # joint states, no wrench
    wait_for(lambda: listener.decisions, 5)
    time.sleep(0.3)
    assert not listener.commands and not any(d.release for d in listener.decisions)
    assert "no force at the object from the wrist sensor" in listener.decisions[0].reason
    status = query_json(client, keys.status_key(ROBOT, "fusion"))
    assert status["push_guard_source"] == "wrench"
    for token in live:
        token.undeclare()


def test_a_malformed_action_is_refused_counted_and_explained(router, client, spawn) -> None:
    start_fusion(spawn, router, client, "--policy", "torque")
    live = tokens(client, ALL)
    listener = Listener(client)
    time.sleep(0.3)
    script = [e for e in scripted_handover(time.time_ns()) if not e[1].endswith("/action")]
    script.append((1300 * MS, keys.topic_key(ROBOT, "action"), b"\x93\x01\x02"))
    script.sort(key=lambda entry: entry[0])
    publish(client, script)
    wait_for(lambda: listener.decisions, 5)
    [decision] = listener.decisions
    assert not decision.release and "a malformed action was refused" in decision.reason
    status = query_json(client, keys.status_key(ROBOT, "fusion"))
    assert status["rejected"] >= 1 and not listener.commands
    for token in live:
        token.undeclare()


@pytest.mark.parametrize("offset_ms", [2000, -2000])
def test_a_camera_clock_off_by_two_seconds_keeps_and_is_reported(
    router, client, spawn, offset_ms: float
) -> None:
    start_fusion(spawn, router, client, "--policy", "fusion")
    live = tokens(client, ALL)
    listener = Listener(client)
    time.sleep(0.3)
    publish(client, scripted_handover(time.time_ns(), camera_offset_ms=offset_ms))
    wait_for(lambda: listener.decisions, 5)
    time.sleep(0.5)
    assert not listener.commands and not any(d.release for d in listener.decisions)
    [decision] = listener.decisions
    side = "ahead of" if offset_ms > 0 else "behind"
    assert f"ms {side} the robot's (max ±500 ms); its frames are not paired" in decision.reason
    status = query_json(client, keys.status_key(ROBOT, "fusion"))
    assert abs(status["camera_skew_ms"][ROBOT] - offset_ms) < 100, status
    assert status["state"][ROBOT] in ("holding", "acting")  # an early keep awaits its window
    assert status["decisions"][ROBOT]["skewed_frames"] > 50
    for token in live:
        token.undeclare()


def test_stamps_that_go_backwards_are_rejected_and_counted(router, client, spawn) -> None:
    start_fusion(spawn, router, client, "--policy", "fusion")
    live = tokens(client, ALL)
    listener = Listener(client)
    time.sleep(0.3)
    script = scripted_handover(time.time_ns())
    frames = [e for e in script if e[1].endswith("/fingertips")]
    # Ten frames before the last are sent again, later, with their old stamps and new seqs.
    replayed = []
    for index, (offset, key, payload) in enumerate(frames[-11:-1]):
        frame = schemas.decode(payload, schemas.FingertipDetections)
        again = msgspec.structs.replace(frame, seq=1000 + index)
        replayed.append((offset + 400 * MS, key, schemas.encode(again)))
    publish(client, sorted(script + replayed, key=lambda entry: entry[0]))
    time.sleep(0.5)
    status = query_json(client, keys.status_key(ROBOT, "fusion"))
    assert status["rejected_by_reason"].get("stamp") == 10, status
    assert [d.release for d in listener.decisions] == [True]
    for token in live:
        token.undeclare()


def _decisions_of_a_replay(router, client, spawn, path: Path) -> list[dict]:
    proc = start_fusion(spawn, router, client, "--policy", "fusion")
    listener = Listener(client)
    time.sleep(0.3)
    replay = spawn("replay", str(path), "--connect", router)
    assert replay.popen.wait(30) == 0, replay.output()
    time.sleep(0.5)
    listener.close()
    proc.terminate(5)
    return [
        {k: v for k, v in msgspec.to_builtins(d).items() if k != "seq"} for d in listener.decisions
    ]


def test_replaying_a_recorded_session_gives_the_same_decisions(
    router, client, spawn, tmp_path: Path
) -> None:
    path = tmp_path / "session.mcap"
    writer = RecordingWriter(path)
    base = time.time_ns()
    for offset, key, payload in scripted_handover(base) + [
        (offset + 2_500 * MS, key, payload)
        for offset, key, payload in scripted_handover(base + 2_500 * MS, "push")
    ]:
        writer.write(key, payload, base + offset)
    writer.close()
    live = tokens(client, ALL)
    first = _decisions_of_a_replay(router, client, spawn, path)
    second = _decisions_of_a_replay(router, client, spawn, path)
    # A replay's pacing can deliver one gripper state more or fewer before a decision (20 ms
    # apart in one CI run): it must be one the session recorded; the rest repeats exactly.
    recorded = recorded_gripper_stamps(path)
    for decision in first + second:
        stamp = decision["evidence_stamps"].pop("gripper/state", None)
        assert stamp is None or stamp in recorded
    assert first == second
    assert [d["release"] for d in first][:1] == [True]
    for token in live:
        token.undeclare()
