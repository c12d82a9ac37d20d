"""Fuzzing the input path, and properties of the synchroniser and the release state machine.

The campaign over real Zenoh into the running services is in ``tests/test_faults.py``; the
full-size one (100 000 payloads per key) is ``bench/bench_fuzz.py``.
"""

import random

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from common import keys, schemas, vocabulary
from common.sync import ApproximateTimeSynchronizer
from common.vocabulary import POLICIES, RECEIVE_ACTIONS
from services.fusion.policies import POLICY_TABLE, required_services
from tests.examples import examples
from tests.test_fusion_machine import MS, T0, Rig
from tools.fuzz import INPUT_TOPICS, FuzzCrashError, Oracle, candidates, refused_payloads

SEEDS = {type(m): schemas.encode(m) for m in examples()}
CI_PAYLOADS_PER_KEY = 5_000


@pytest.mark.parametrize("topic", INPUT_TOPICS)
def test_the_input_path_refuses_every_mutated_payload_of_a_key_and_never_crashes(
    topic: str,
) -> None:
    key = keys.topic_key("gen3", topic)
    oracle = Oracle("gen3")
    payloads, skipped = refused_payloads(
        key, SEEDS[keys.TOPICS[topic]], CI_PAYLOADS_PER_KEY, oracle, random.Random(topic)
    )
    counters = oracle.gate.counters
    assert len(payloads) == CI_PAYLOADS_PER_KEY and skipped < CI_PAYLOADS_PER_KEY * 0.1
    assert counters.rejected == CI_PAYLOADS_PER_KEY  # each one counted, once
    assert counters.received == CI_PAYLOADS_PER_KEY + skipped
    # The campaign reaches past the first check: every kind of refusal is exercised.
    assert {"undecodable", "schema", "invalid", "robot"} <= set(counters.rejected_by_reason)


def test_maps_nested_a_hundred_thousand_deep_are_refused_not_a_crash() -> None:
    # Found by the campaign: msgspec raised RecursionError, which escaped the input path.
    oracle = Oracle("gen3")
    bomb = b"\x81\xa1k" * 100_000 + b"\xc0"
    assert oracle.refuses(keys.topic_key("gen3", "decision"), bomb)
    assert oracle.gate.counters.rejected_by_reason == {"undecodable": 1}


def test_a_crash_in_the_input_path_is_reported_with_its_payload(monkeypatch) -> None:
    oracle = Oracle("gen3")

    def broken(*_args, **_kwargs):
        raise IndexError("boom")

    monkeypatch.setattr(schemas, "decode", broken)
    with pytest.raises(FuzzCrashError, match="boom"):
        oracle.refuses(keys.topic_key("gen3", "action"), b"\x80")


def test_candidates_are_varied_and_reproducible() -> None:
    seed = SEEDS[schemas.JointState]
    first = [p for p, _ in zip(candidates(seed, random.Random(1)), range(500), strict=False)]
    again = [p for p, _ in zip(candidates(seed, random.Random(1)), range(500), strict=False)]
    assert first == again and len(set(first)) > 450


@settings(max_examples=2000, deadline=None)
@given(st.binary(max_size=2048))
def test_any_bytes_decode_or_are_refused(data: bytes) -> None:
    try:
        message = schemas.decode(data)
    except schemas.SchemaError as error:
        assert error.category in ("undecodable", "schema", "invalid", "non-finite")
    else:
        assert schemas.decode(schemas.encode(message)) == message


# ---- the synchroniser -------------------------------------------------------------------
SLOP = 20


@settings(max_examples=300, deadline=None)
@given(
    streams=st.integers(2, 4),
    queue_size=st.integers(1, 12),
    pushes=st.lists(st.tuples(st.integers(0, 3), st.integers(0, 400)), max_size=200),
)
def test_synchroniser_sets_lie_within_the_slop_and_use_each_message_once(
    streams: int, queue_size: int, pushes: list[tuple[int, int]]
) -> None:
    sync: ApproximateTimeSynchronizer[tuple[int, int, int]] = ApproximateTimeSynchronizer(
        streams, queue_size, SLOP
    )
    used: set[tuple[int, int, int]] = set()
    for index, (stream, stamp) in enumerate(pushes):
        stream %= streams
        synced = sync.push(stream, stamp, (stream, stamp, index))
        for queue in range(streams):
            assert len(sync.pending(queue)) <= queue_size  # memory stays bounded
        if synced is None:
            continue
        assert synced.spread_ns <= SLOP and len(synced.items) == streams
        assert synced.items[stream] == (stream, stamp, index)  # the new message completes it
        for s, (item_stream, item_stamp, _) in enumerate(synced.items):
            assert item_stream == s and item_stamp == synced.stamps[s]
            # Everything at or before the message used is gone (message_filters' Python
            # policy; a message that arrives later still may pair, as it does there).
            assert all(p > item_stamp for p, _ in sync.pending(s))
        assert not used & set(synced.items)
        used |= set(synced.items)


# ---- the release state machine --------------------------------------------------------------
SERVICES = ("robot_bridge", "gripper", "torque_classifier", "fingertip_detector")
# Mostly inputs that could make a release, so that the properties are tested on releases.
near_or_far = st.one_of(st.integers(-40, 10), st.integers(-40, 10), st.integers(-2500, 2500))
tips = st.one_of(st.just(4), st.integers(0, 5))
receive_or_not = st.one_of(
    st.sampled_from(sorted(RECEIVE_ACTIONS)), st.sampled_from(vocabulary.ACTION_LABELS)
)
act = st.tuples(
    st.just("action"),
    receive_or_not,
    st.integers(-700, 0),  # onset, ms before the window's end
    st.booleans(),  # complete
    near_or_far,  # stamp offset from the robot's clock, ms
    st.booleans(),  # probabilities that contradict the label
)
events = st.one_of(
    st.tuples(st.just("advance"), st.integers(25, 400), st.floats(-20, 20)),
    *[st.tuples(st.just("advance"), st.integers(25, 100), st.just(0.0))] * 2,
    st.tuples(st.just("silence"), st.integers(100, 1500)),
    st.tuples(
        st.just("gripper"),
        st.sampled_from(("pinch", "power", "pinch", "power", "closing", "released", "open")),
        st.sampled_from((True, True, True, False)),
    ),
    st.tuples(st.just("alive"), st.sampled_from(SERVICES), st.sampled_from((True, True, False))),
    *[act] * 3,
    *[st.tuples(st.just("frame"), st.booleans(), tips, near_or_far)] * 3,
    st.tuples(st.just("malformed"), st.sampled_from(("action", "fingertips", "gripper/state"))),
)


def run_script(policy: str, script: list[tuple]) -> int:
    """Feed the machine the script; check every release it makes; return how many."""
    rig = Rig(policy).holding()
    alive = set(SERVICES)
    config = rig.machine.config
    releases: dict[int, int] = {}
    last_joint = last_gripper = rig.arrival
    for step in script:
        before = len(rig.decisions)
        kind = step[0]
        if kind == "advance":
            effort = [step[2]] * 7
            for _ in range(max(1, round(step[1] / 25))):
                rig.t += 25 * MS
                rig.arrival += 25 * MS
                rig.joint(effort)
                last_joint = rig.arrival
                if rig.machine.gripper_state is not None:
                    state = rig.machine.gripper_state
                    rig.gripper(state.grasp, state.holding)
                    last_gripper = rig.arrival
        elif kind == "silence":
            rig.arrival += step[1] * MS  # nothing arrives: a stalled bridge and gripper
        elif kind == "gripper":
            rig.gripper(step[1], step[2])
            last_gripper = rig.arrival
        elif kind == "alive":
            rig.machine.liveliness(step[1], step[2])
            (alive.add if step[2] else alive.discard)(step[1])
        elif kind == "action":
            _, label, onset_ms, complete, stamp_ms, contradict = step
            probs = None
            if contradict:
                probs = {x: (0.9 if x != label else 0.05) for x in vocabulary.ACTION_LABELS}
            stamp = rig.t + stamp_ms * MS
            rig.action(
                label,
                onset_ms=(stamp - T0) / MS + onset_ms,  # never after the window's end
                complete=complete,
                stamp=stamp,
                probs=probs,
            )
        elif kind == "frame":
            _, grasped, tips, offset = step
            rig.frame(grasped, tips, stamp=rig.t + offset * MS)
        else:
            rig.decisions += rig.machine.malformed(step[1], "fuzzed", rig.arrival)
        for decision in rig.decisions[before:]:
            if not decision.release:
                continue
            releases[decision.handover] = releases.get(decision.handover, 0) + 1
            assert releases[decision.handover] == 1, "two releases in one handover"
            assert required_services(policy) <= alive, decision.reason
            assert rig.arrival - last_joint <= config.input_timeout_ms * MS, decision.reason
            assert rig.arrival - last_gripper <= config.input_timeout_ms * MS, decision.reason
            state = rig.machine.gripper_state
            assert state is not None and state.holding and state.grasp in ("pinch", "power")
            for stream, age_ms in decision.ages_ms.items():
                assert -config.slop_ms <= age_ms <= config.max_age_ms, (stream, decision.reason)
            if POLICY_TABLE[policy].uses("action"):
                assert decision.action in RECEIVE_ACTIONS and "action" in decision.ages_ms
            if POLICY_TABLE[policy].uses("fingertips"):
                assert decision.grasped is True and "fingertips" in decision.ages_ms
            if policy in ("force", "force+vision"):
                assert decision.force_n is not None and "force" in decision.ages_ms
    return sum(releases.values())


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(policy=st.sampled_from(POLICIES), script=st.lists(events, min_size=5, max_size=60))
def test_any_input_sequence_gives_at_most_one_release_per_handover_and_only_on_fresh_evidence(
    policy: str, script: list[tuple]
) -> None:
    if run_script(policy, script):
        event(f"{policy} released")


def _handover_walk(rng: random.Random, policy: str) -> list[tuple]:
    """Handovers as the pipeline would report them, with faults sprinkled in."""
    script: list[tuple] = []
    force = policy in ("force", "force+vision")
    for _ in range(rng.randint(1, 3)):
        script.append(("gripper", rng.choice(("pinch", "power")), True))
        script.append(("advance", rng.randint(100, 600), 0.0))
        label = rng.choice(vocabulary.ACTION_LABELS)
        pull = rng.uniform(-40, 40)  # joint torque offset while the receiver acts
        for tick in range(rng.randint(4, 30)):
            script.append(("advance", 25, pull if force and tick > 2 else 0.0))
            if tick % 2 == 0:
                far = rng.random() < 0.05
                offset = rng.randint(-2500, 2500) if far else rng.randint(-40, 5)
                script.append(("frame", rng.random() < 0.8, rng.choice((3, 4, 5, 2)), offset))
            if rng.random() < 0.15:
                stamp = rng.randint(-600, 400) if rng.random() < 0.1 else 0
                onset = -rng.randint(0, 600)
                contradict, complete = rng.random() < 0.05, rng.random() < 0.4
                script.append(("action", label, onset, complete, stamp, contradict))
            fault = rng.random()
            if fault < 0.02:
                script.append(("silence", rng.randint(100, 1500)))
            elif fault < 0.04:
                script.append(("alive", rng.choice(SERVICES), rng.random() < 0.5))
            elif fault < 0.05:
                script.append(("malformed", rng.choice(("action", "fingertips"))))
            elif fault < 0.06:
                grasp = rng.choice(("pinch", "closing", "open"))
                script.append(("gripper", grasp, rng.random() < 0.7))
        script.append(("gripper", "released", rng.random() < 0.3))  # it let go, or not
        script.append(("advance", rng.randint(25, 200), 0.0))
    return script


@pytest.mark.parametrize("policy", POLICIES)
def test_a_thousand_faulty_handovers_release_only_on_fresh_receive_evidence(policy: str) -> None:
    rng = random.Random(policy)
    released = sum(run_script(policy, _handover_walk(rng, policy)) > 0 for _ in range(1000))
    assert released > 100, f"only {released} of 1000 walks released: the check saw too few"
