"""Peer comparison: MiniRocket (aeon) beside the FCN on the same torque windows and split.

MiniRocket's 10 000 features → a ridge classifier with built-in cross-validation, trained
on the FCN's training and validation subjects, scored on its held-out subjects (the split
is read from the FCN's metrics.json, so both see exactly the same windows). Reports
accuracy, receive-vs-not accuracy, training time and per-window inference time (one window
at a time, p50/p99), beside the FCN's figures.

Run: .venv/bin/python -m bench.bench_minirocket --data dataset.npz
     [--model services/torque_classifier/models/fcn.pt]
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np

from bench._harness import percentile, result
from common.vocabulary import RECEIVE_ACTIONS
from services.torque_classifier.service import THESIS_MODEL as DEFAULT_MODEL


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    parser.add_argument("--timed-windows", type=int, default=300)
    args = parser.parse_args()
    from aeon.transformations.collection.convolution_based import MiniRocket
    from sklearn.linear_model import RidgeClassifierCV

    data = np.load(args.data)
    fcn = json.loads((args.model.parent / "metrics.json").read_text())
    subjects = fcn["subjects"]
    train = np.isin(data["subjects"], subjects["train"] + subjects["validation"])
    test = np.isin(data["subjects"], subjects["test"])
    windows, labels = data["windows"].astype(np.float64), data["labels"]
    started = time.perf_counter()
    rocket = MiniRocket(random_state=0)
    features = rocket.fit_transform(windows[train])
    ridge = RidgeClassifierCV(alphas=np.logspace(-3, 3, 10)).fit(features, labels[train])
    training_s = time.perf_counter() - started
    predicted = ridge.predict(rocket.transform(windows[test]))
    names = [str(n) for n in data["label_names"]]
    receive = np.array([n in RECEIVE_ACTIONS for n in names])
    accuracy = float((predicted == labels[test]).mean())
    receive_accuracy = float((receive[predicted] == receive[labels[test]]).mean())
    latencies = []
    for window in windows[test][: args.timed_windows]:
        begun = time.perf_counter()
        ridge.predict(rocket.transform(window[None]))
        latencies.append((time.perf_counter() - begun) * 1e3)
    p50, p99 = percentile(latencies, 50), percentile(latencies, 99)
    fcn_test = fcn["test"]
    print(f"held-out subjects {subjects['test']} ({int(test.sum())} windows)")
    print(
        f"MiniRocket: accuracy {accuracy:.4f}, receive-vs-not {receive_accuracy:.4f}, "
        f"training {training_s:.1f} s, per window p50 {p50:.2f} ms p99 {p99:.2f} ms"
    )
    print(
        f"FCN:        accuracy {fcn_test['accuracy']:.4f}, receive-vs-not "
        f"{fcn_test['receive_accuracy']:.4f}, training {fcn['training_s']:.1f} s"
    )
    result(
        minirocket_accuracy=round(accuracy, 4),
        minirocket_receive_accuracy=round(receive_accuracy, 4),
        minirocket_training_s=round(training_s, 1),
        minirocket_p50_ms=round(p50, 3),
        minirocket_p99_ms=round(p99, 3),
        fcn_accuracy=fcn_test["accuracy"],
        fcn_training_s=fcn["training_s"],
    )


if __name__ == "__main__":
    main()
