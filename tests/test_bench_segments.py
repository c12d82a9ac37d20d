"""bench_scale's observer: where a release decision's time goes, stamped by a quiet process."""

import time

import pytest

from bench._harness import router
from bench.segments import Observer, segments
from common import keys, schemas, vocabulary
from common.session import ZenohSettings, close_session, open_session

MS = 1_000_000


def _estimate(robot: str, stamp_ns: int, latency_ms: float) -> schemas.ActionEstimate:
    probs = {label: 0.0 for label in vocabulary.ACTION_LABELS}
    probs["pull"] = 1.0
    return schemas.ActionEstimate(
        robot=robot, seq=0, stamp_ns=stamp_ns, onset_ns=stamp_ns - 300 * MS,
        window_end_ns=stamp_ns, label="pull", probs=probs, complete=False, model="test",
        latency_ms=latency_ms,
    )  # fmt: skip


def _release(robot: str, action_ns: int, joints_ns: int, trigger: str) -> schemas.ReleaseDecision:
    return schemas.ReleaseDecision(
        robot=robot, seq=0, stamp_ns=joints_ns, release=True, policy="fusion", reason="test",
        action="pull", grasped=True, onset_ns=action_ns - 300 * MS, latency_ms=300.0,
        evidence_stamps={"action": action_ns, "joint_states": joints_ns,
                         "gripper/state": joints_ns + 50 * MS},
        trigger=trigger,
    )  # fmt: skip


def test_a_release_splits_into_the_classifiers_the_ways_and_fusions_shares() -> None:
    t = 1_800_000_000_000_000_000
    rows = {
        "estimates": [
            {"robot": "r1", "stamp_ns": t, "published_ns": t + 3 * MS, "arrived_ns": t + 4 * MS},
        ],
        "releases": [
            # newest evidence the joint state 1 ms after the window's end; gripper/state is
            # not evidence of the act and is left out
            {"robot": "r1", "trigger": "action", "arrived_ns": t + 6 * MS,
             "evidence_stamps": {"action": t, "joint_states": t + MS, "gripper/state": t + 9 * MS}},
            # vision set it off: no estimate of its own to split
            {"robot": "r1", "trigger": "vision", "arrived_ns": t + 9 * MS,
             "evidence_stamps": {"action": t, "fingertips": t + 2 * MS}},
        ],
    }  # fmt: skip
    summary = segments(rows)
    assert summary["releases"] == 1 and summary["unmatched"] == 1
    # published 3 ms after the window's end, 2 ms after the newest evidence
    assert summary["classify_ms_p50"] == 2.0
    assert summary["to_fusion_ms_p50"] == 1.0
    assert summary["fusion_ms_p99"] == 2.0
    assert summary["overhead_ms_p50"] == 5.0  # the three together


@pytest.mark.timeout(60)
def test_the_observer_process_stamps_what_the_pipeline_publishes_through_a_real_router(
    tmp_path,
) -> None:
    with router() as endpoint:
        session = open_session(ZenohSettings(connect=[endpoint]))
        try:
            with Observer(endpoint, tmp_path / "segments.json") as observer:
                actions = session.declare_publisher(keys.topic_key("r1", "action"))
                decisions = session.declare_publisher(keys.topic_key("r1", "decision"))
                stamp = time.time_ns() - 5 * MS
                actions.put(schemas.encode(_estimate("r1", stamp, latency_ms=2.0)))
                time.sleep(0.2)
                decisions.put(schemas.encode(_release("r1", stamp, stamp + MS, "action")))
                time.sleep(0.5)
        finally:
            close_session(session)
        summary = observer.summary()
    assert summary["releases"] == 1 and summary["unmatched"] == 0, summary
    # published 2 ms after the window's end, which is 1 ms before the newest evidence
    assert summary["classify_ms_p50"] == 1.0
    # the estimate reached the observer after its publication; the release 0.2 s after that
    assert 0 <= summary["to_fusion_ms_p50"] < 1000
    assert 190 <= summary["fusion_ms_p50"] < 1000
    assert summary["overhead_ms_p50"] >= summary["fusion_ms_p50"]
