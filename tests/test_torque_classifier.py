"""torque_classifier: the live service, the committed models, inference and prefixes."""

import numpy as np
import pytest

from common.mcap_io import read_metadata
from common.vocabulary import ACTION_LABELS
from services.torque_classifier.onset import (
    WINDOW,
)


def test_the_service_classifies_replayed_trials_for_two_robots(
    small_dataset, tmp_path, router, client, spawn
) -> None:
    import threading
    import time

    import msgpack

    from common import schemas
    from services.torque_classifier.train import train
    from tests.conftest import alive_tokens, query_json, wait_for

    data = dict(np.load(small_dataset / "windows.npz"))
    train(data, tmp_path / "model", epochs=5, test_subjects=["d03"], quiet=True)
    spawn(
        "torque_classifier",
        "--robot",
        "gen3,gen3b",
        "--connect",
        router,
        "--model",
        str(tmp_path / "model" / "model.pt"),
        "--no-early",
    )
    wait_for(lambda: alive_tokens(client, "handover/gen3b/alive/torque_classifier"), 30)
    got: dict[str, list] = {}
    lock = threading.Lock()

    def on_sample(sample) -> None:
        message = schemas.decode(sample.payload.to_bytes())  # everything published validates
        with lock:
            got.setdefault(str(sample.key_expr), []).append(message)

    subscriber = client.declare_subscriber("handover/*/action", on_sample)
    windows = client.declare_subscriber("handover/*/torque/window", on_sample)
    trial = small_dataset / "trials" / "pull" / "d01_pull_000.mcap"
    for robot in ("gen3", "gen3b"):
        replay = spawn(
            "replay",
            str(trial),
            "--connect",
            router,
            "--speed",
            "3",
            "--robot",
            robot,
            "--settle",
            "0.3",
        )
        assert replay.popen.wait(60) == 0, replay.output()
    # Bad input after the trial: NaN, another schema, a repeated and an earlier stamp.
    good = msgpack.unpackb(
        schemas.encode(
            schemas.JointState(
                stamp_ns=1_700_000_099_000_000_000,
                seq=9000,
                robot="gen3",
                name=list(schemas.JOINT_NAMES),
                position=[0.0] * 7,
                velocity=[0.0] * 7,
                effort=[0.0] * 7,
            )
        )
    )
    key = "handover/gen3/joint_states"
    client.put(key, msgpack.packb({**good, "effort": [float("nan")] * 7}))
    client.put(
        key,
        schemas.encode(
            schemas.GripperCommand(
                stamp_ns=1, seq=0, robot="gen3", command="hold", decision_seq=-1, issuer="x"
            )
        ),
    )
    client.put(key, msgpack.packb(good))
    client.put(key, msgpack.packb(good))  # the same message again: not used, not refused
    client.put(key, msgpack.packb({**good, "stamp_ns": good["stamp_ns"] - 10_000_000}))
    wait_for(lambda: len(got.get("handover/gen3b/action", [])) >= 1, 10)
    time.sleep(0.5)
    subscriber.undeclare()
    windows.undeclare()
    status = query_json(client, "handover/gen3/status/torque_classifier")
    assert status["rejected_by_reason"] == {"non-finite": 1, "schema": 1, "stamp": 1}
    assert status["repeated"] == 1
    meta = read_metadata(trial)
    for robot in ("gen3", "gen3b"):
        (estimate,) = got[f"handover/{robot}/action"]
        (window,) = got[f"handover/{robot}/torque/window"]
        assert estimate.robot == robot and estimate.complete and window.complete
        assert abs(estimate.onset_ns - int(meta["onset_ns"])) < 300_000_000
        assert estimate.window_end_ns - estimate.onset_ns == pytest.approx(39 * 25_000_000)
        assert window.onset_ns == estimate.onset_ns and len(window.effort[0]) == WINDOW
        assert sum(estimate.probs.values()) == pytest.approx(1.0)


def test_the_service_publishes_an_early_estimate_before_the_window(
    small_dataset, tmp_path, router, client, spawn
) -> None:
    import threading

    from common import schemas
    from services.torque_classifier.early import MIN_PREFIX, train_early
    from services.torque_classifier.model import Classifier
    from services.torque_classifier.train import train
    from tests.conftest import alive_tokens, wait_for

    data = dict(np.load(small_dataset / "windows.npz"))
    train(data, tmp_path / "full", epochs=3, test_subjects=["d03"], quiet=True)
    train_early(data, tmp_path / "early", epochs=3, test_subjects=["d03"], quiet=True)
    early = Classifier.load(tmp_path / "early" / "model.pt")
    assert early.config.early_threshold is not None
    early.config.early_threshold = 0.0  # confident at once: decides on the first prefix
    early.save(tmp_path / "early" / "eager.pt")
    spawn(
        "torque_classifier",
        "--connect",
        router,
        "--model",
        str(tmp_path / "full" / "model.pt"),
        "--early-model",
        str(tmp_path / "early" / "eager.pt"),
    )
    wait_for(lambda: alive_tokens(client, "handover/gen3/alive/torque_classifier"), 30)
    got: list = []
    lock = threading.Lock()

    def on_sample(sample) -> None:
        with lock:
            got.append(schemas.decode(sample.payload.to_bytes()))

    subscribers = [
        client.declare_subscriber(k, on_sample)
        for k in ("handover/gen3/action", "handover/gen3/torque/window")
    ]
    trial = small_dataset / "trials" / "push" / "d02_push_001.mcap"
    replay = spawn("replay", str(trial), "--connect", router, "--speed", "3", "--settle", "0.3")
    assert replay.popen.wait(60) == 0
    wait_for(lambda: sum(isinstance(m, schemas.ActionEstimate) for m in got) >= 2, 10)
    for subscriber in subscribers:
        subscriber.undeclare()
    estimates = [m for m in got if isinstance(m, schemas.ActionEstimate)]
    windows = [m for m in got if isinstance(m, schemas.TorqueWindow)]
    by_onset: dict[int, list] = {}
    for estimate in estimates:
        by_onset.setdefault(estimate.onset_ns, []).append(estimate)
    for onset, pair in by_onset.items():
        # Per onset: one early decision, then the full second's.
        assert [e.complete for e in pair] == [False, True], onset
        assert pair[0].model == "fcn-early" and pair[0].window_end_ns < pair[1].window_end_ns
    early_window = next(w for w in windows if not w.complete)
    assert len(early_window.effort[0]) == MIN_PREFIX


@pytest.mark.parametrize(
    ("model", "early", "card", "channels"),
    [
        ("wrench.pt", "wrench-early.pt", "WRENCH_MODEL_CARD.md", 6),
        ("fcn.pt", "fcn-early.pt", "MODEL_CARD.md", 7),
    ],
)
def test_the_committed_models_load_and_describe_themselves(
    model: str, early: str, card: str, channels: int
) -> None:
    from services.torque_classifier.model import Classifier
    from services.torque_classifier.service import MODELS

    full, quick = Classifier.load(MODELS / model), Classifier.load(MODELS / early)
    assert full.config.labels == quick.config.labels == list(ACTION_LABELS)
    assert full.config.layout == "channels" and full.config.early_threshold is None
    assert quick.config.early_threshold is not None and 0.5 <= quick.config.early_threshold < 1
    assert full.config.inputs == quick.config.inputs == ("wrench" if channels == 6 else "torque")
    assert (MODELS / card).read_text().count("Held-out subjects") == 1
    window = np.zeros((1, channels, WINDOW))
    assert full.probabilities(window).sum() == pytest.approx(1.0)


@pytest.mark.parametrize("model", ["wrench.pt", "wrench-early.pt", "fcn.pt", "fcn-early.pt"])
def test_inference_gives_the_networks_own_probabilities_bit_for_bit(model: str) -> None:
    """The classifier infers through torch's functional operations, not the modules: the
    same numbers as the trained network's forward, for every prefix an early model sees."""
    import torch

    from services.torque_classifier.model import MIN_PREFIX, Classifier, arrange
    from services.torque_classifier.service import MODELS

    classifier = Classifier.load(MODELS / model)
    channels = len(classifier.config.joint_scale)
    rng = np.random.default_rng(7)
    for length in range(MIN_PREFIX, WINDOW + 1):
        for count in (1, 16):
            windows = rng.normal(0.0, 3.0, (count, channels, length))
            with torch.no_grad():
                logits = classifier.model(arrange(windows, classifier.config))
                expected = torch.softmax(logits, dim=-1).numpy().astype(float)
            assert np.array_equal(classifier.probabilities(windows), expected)


@pytest.mark.parametrize("model", ["wrench-early.pt", "fcn-early.pt"])
def test_a_growing_prefix_gets_the_networks_probabilities_from_its_new_columns_alone(
    model: str,
) -> None:
    """The early model on an act's prefix, one sample more at each joint state: only the
    columns the new sample reaches are computed, and each prefix's probabilities are the
    network's to float rounding. A prefix that does not extend the last (a new act, a
    shorter one, a re-cut start) is computed whole, and is right too."""
    from services.torque_classifier.model import MIN_PREFIX, Classifier
    from services.torque_classifier.prefixes import GrowingPrefix
    from services.torque_classifier.service import MODELS

    classifier = Classifier.load(MODELS / model)
    growing = GrowingPrefix(classifier, WINDOW)
    rng = np.random.default_rng(5)
    channels = len(classifier.config.joint_scale)
    acts = []
    for _ in range(6):
        act = np.cumsum(rng.normal(0.0, 1.0, (channels, WINDOW)), axis=1)
        acts.append(act - act[:, :1])
    acts[3] = acts[2] + np.where(np.arange(WINDOW) >= 20, 0.5, 0.0)  # differs from column 20
    prefixes = [act[:, :length] for act in acts for length in range(MIN_PREFIX, WINDOW + 1)]
    prefixes += [acts[0][:, :10], acts[0][:, :11], acts[1][:, :30]]  # back, then on
    for prefix in prefixes:
        alone = classifier.probabilities(prefix[None])[0]
        np.testing.assert_allclose(growing.probabilities(prefix), alone, atol=1e-5)
    assert growing.whole == len(acts) + 2


def test_a_growing_prefix_refuses_what_it_cannot_hold() -> None:
    from services.torque_classifier.model import Classifier
    from services.torque_classifier.prefixes import GrowingPrefix
    from services.torque_classifier.service import MODELS

    early = Classifier.load(MODELS / "wrench-early.pt")
    with pytest.raises(ValueError, match="a prefix of 41 samples"):
        GrowingPrefix(early, WINDOW).probabilities(np.zeros((6, WINDOW + 1)))
    early.config.layout = "thesis"
    with pytest.raises(ValueError, match="channels layout"):
        GrowingPrefix(early, WINDOW)


def test_a_pipeline_with_a_growing_prefix_decides_as_the_network_does() -> None:
    """Scenario streams through two pipelines, the early model's passes made whole through
    torch in one and from the growing prefix in the other: the same estimates."""
    from common import gen3
    from services.torque_classifier.model import Classifier
    from services.torque_classifier.pipeline import RobotPipeline
    from services.torque_classifier.service import DEFAULT_EARLY_MODEL, DEFAULT_MODEL
    from sim.scenarios import plan_scenario
    from tools.scenario_play import JOINT_PERIOD_S, simulate_torques

    main, early = Classifier.load(DEFAULT_MODEL), Classifier.load(DEFAULT_EARLY_MODEL)
    names = ("pull", "bump-hold", "push-held", "bump-ringing-pull")
    streams = simulate_torques([plan_scenario(n, "sc07", k) for k, n in enumerate(names)], 31)
    position, still = np.asarray(gen3.Q_HANDOVER), np.zeros(7)
    period_ns = round(JOINT_PERIOD_S * 1e9)
    growing, whole = RobotPipeline(main, early), RobotPipeline(main, early)
    whole.growing = None
    assert growing.growing is not None
    for torques in streams:
        for pipeline in (growing, whole):
            pipeline.restart()
        for k, effort in enumerate(torques):
            args = (k * period_ns, position, still, effort)
            got, expected = growing.push(*args), whole.push(*args)
            assert [(e.label, e.ready.onset_ns, e.ready.complete) for e in got] == [
                (e.label, e.ready.onset_ns, e.ready.complete) for e in expected
            ]
            for a, b in zip(got, expected, strict=True):
                np.testing.assert_allclose(a.probabilities, b.probabilities, atol=1e-5)
    assert growing.decided_early is not None  # early decisions among them


def test_stamps_going_back_are_rejected_unless_the_stream_restarted() -> None:
    from common import schemas
    from common.session import ZenohSettings
    from services.torque_classifier.service import TorqueClassifier

    service = TorqueClassifier(["gen3"], ZenohSettings())  # no session: input logic only
    key = "handover/gen3/joint_states"

    def state(stamp_ns: int, seq: int) -> schemas.JointState:
        return schemas.JointState(
            stamp_ns=stamp_ns,
            seq=seq,
            robot="gen3",
            name=list(schemas.JOINT_NAMES),
            position=[0.0] * 7,
            velocity=[0.0] * 7,
            effort=[0.0] * 7,
        )

    base = 1_700_000_000_000_000_000
    for seq in range(3):
        service._on_joint_state("gen3", key, state(base + seq * 25_000_000, seq + 10))
    service._on_joint_state("gen3", key, state(base, 13))  # back, seq running on
    # The last one's instant again, on a message of its own: not refused (PROTOCOL.md
    # refuses stamps that go back), but a stream takes one sample per instant.
    service._on_joint_state("gen3", key, state(base + 50_000_000, 14))
    assert service.counters.snapshot()["rejected_by_reason"] == {"stamp": 1}
    assert service.counters.snapshot()["repeated"] == 1
    restarts = service.pipelines["gen3"].stream.restarts
    service._on_joint_state("gen3", key, state(base - 5_000_000_000, 0))  # a new publisher
    assert service.pipelines["gen3"].stream.restarts == restarts + 1
    service._on_joint_state("gen3", key, state(base - 4_975_000_000, 1))
    assert service.counters.snapshot()["rejected"] == 1
