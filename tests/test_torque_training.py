"""torque_classifier: bag import, the dataset, training."""

import numpy as np
import pytest

from services.torque_classifier.onset import (
    WINDOW,
)
from tests.conftest import quiet_torques


def _write_bag(path, kind: str, effort: np.ndarray, rate: float = 40.0) -> None:
    """A thesis-lab style trial: sensor_msgs/JointState on /joint_states, written by rosbags."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if kind == "ros1" else Stores.ROS2_HUMBLE)
    joint_state = store.types["sensor_msgs/msg/JointState"]
    header, stamp = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    if kind == "ros1":
        from rosbags.rosbag1 import Writer

        writer, serialize = Writer(path), store.serialize_ros1
    else:
        from rosbags.rosbag2 import Writer

        writer, serialize = Writer(path, version=8), store.serialize_cdr
    # The gripper's joints on the same topic, as a combined robot description may publish.
    names = ["joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6", "joint_7"]
    with writer:
        connection = writer.add_connection(
            "/joint_states", joint_state.__msgtype__, typestore=store
        )
        for index, row in enumerate(effort):
            t = 1_600_000_000_000_000_000 + int(index * 1e9 / rate)
            order = names[::-1]  # out of order by name: the builder must map by name
            message = joint_state(
                header=(
                    header(seq=index, stamp=stamp(sec=t // 10**9, nanosec=t % 10**9), frame_id="")
                    if kind == "ros1"
                    else header(stamp=stamp(sec=t // 10**9, nanosec=t % 10**9), frame_id="")
                ),
                name=order,
                position=np.zeros(7),
                velocity=np.zeros(7),
                effort=np.array([row[names.index(n)] for n in order]),
            )
            writer.write(connection, t, serialize(message, joint_state.__msgtype__))


@pytest.mark.parametrize("kind", ["ros1", "ros2"])
def test_a_bag_written_by_rosbags_becomes_a_labelled_window(tmp_path, kind: str) -> None:
    from services.torque_classifier.dataset import build

    effort = quiet_torques()
    effort[80:, 3] += np.minimum(np.arange(100) * 0.5, 6.0)
    folder = tmp_path / "pull"
    folder.mkdir()
    path = folder / ("s07_trial_12.bag" if kind == "ros1" else "s07_trial_12")
    _write_bag(path, kind, effort)
    dataset = build([tmp_path])
    assert len(dataset.rows) == 1, dataset.skipped
    row = dataset.rows[0]
    assert (row["subject"], row["action"], row["trial"]) == ("s07", "pull", 12)
    assert dataset.windows[0].shape == (7, WINDOW)
    assert dataset.windows[0][3, -1] > 5.0  # joint_4's pull, mapped by name


def test_labels_from_names_and_unlabelled_files(tmp_path) -> None:
    from services.torque_classifier.dataset import build, label_from_path

    assert label_from_path(tmp_path / "subject3_pull-up_07.bag") == ("subject3", "pull-up", 7)
    assert label_from_path(tmp_path / "hold" / "s12_t4.bag") == ("s12", "hold", 4)
    (tmp_path / "mystery.bag").write_bytes(b"not a bag")
    dataset = build([tmp_path])
    assert dataset.rows == [] and "no action label" in dataset.skipped[0]["reason"]


def test_the_dataset_holds_every_trial_or_says_why_not(small_dataset) -> None:
    import json

    data = np.load(small_dataset / "windows.npz")
    skipped = json.loads(str(data["skipped"]))
    left_out = [s for s in skipped if not s["reason"].endswith("kept")]
    assert len(data["labels"]) + len(left_out) == 3 * 6 * 4
    assert data["windows"].shape[1:] == (7, WINDOW)
    assert set(data["subjects"].tolist()) == {"d01", "d02", "d03"}
    assert np.allclose(data["windows"][:, :, 0], 0.0)  # baseline removed
    errors = data["onset_error_ms"][~np.isnan(data["onset_error_ms"])]
    assert np.median(np.abs(errors)) < 150


def test_training_is_reproducible_and_reports(small_dataset, tmp_path) -> None:
    from services.torque_classifier.model import Classifier
    from services.torque_classifier.train import train

    data = dict(np.load(small_dataset / "windows.npz"))
    first = train(data, tmp_path / "a", epochs=60, test_subjects=["d03"], quiet=True)
    second = train(data, tmp_path / "b", epochs=60, test_subjects=["d03"], quiet=True)
    assert first["history"] == second["history"]
    assert first["test"] == second["test"]
    # It learns: 60 epochs on the 48 windows of d01 and d02 tell d03's acts apart well above
    # the chance of one in six (0.667 when this was written; 15 epochs gave 0.29).
    assert first["test"]["accuracy"] >= 0.5, first["test"]
    assert first["subjects"]["test"] == ["d03"]
    assert "d03" not in first["subjects"]["train"] + first["subjects"]["validation"]
    for name in ("model.pt", "metrics.json", "training_curve.png", "confusion.png"):
        assert (tmp_path / "a" / name).stat().st_size > 0
    assert (tmp_path / "a" / "checkpoints" / "epoch_0060.pt").is_file()
    assert set(first["test"]["per_class"]) == {
        "no-action",
        "bump",
        "push",
        "hold",
        "pull",
        "pull-up",
    }
    # Save and load give the same answers.
    model = Classifier.load(tmp_path / "a" / "model.pt")
    again = Classifier.load(tmp_path / "a" / "model.pt")
    assert np.array_equal(
        model.probabilities(data["windows"][:10]), again.probabilities(data["windows"][:10])
    )


@pytest.mark.parametrize("layout", ["thesis", "channels"])
def test_both_input_layouts_train(small_dataset, tmp_path, layout: str) -> None:
    from services.torque_classifier.train import train

    data = dict(np.load(small_dataset / "windows.npz"))
    metrics = train(data, tmp_path, layout=layout, epochs=2, test_subjects=["d03"], quiet=True)
    assert metrics["config"]["layout"] == layout
