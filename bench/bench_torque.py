"""torque_classifier: inference latency and throughput, accuracy of a model on its test set.

Per window: one window at a time on one core (torch set to one thread), p50/p99 over
--windows calls (target p99 ≤ 2 ms). Batched: batches of 256 on two threads, windows per
second (target ≥ 2000). Accuracy: the model's held-out report from its metrics.json,
if one lies beside it.

Run: .venv/bin/python -m bench.bench_torque [--model services/torque_classifier/models/fcn.pt]
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from bench._harness import percentile, result
from services.torque_classifier.model import Classifier
from services.torque_classifier.service import DEFAULT_MODEL


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    parser.add_argument("--windows", type=int, default=2000)
    args = parser.parse_args()
    classifier = Classifier.load(args.model)
    rng = np.random.default_rng(0)
    channels = len(classifier.config.joint_scale)
    windows = rng.normal(0, 2, (args.windows, channels, classifier.config.window)).astype(
        np.float32
    )
    torch.set_num_threads(1)
    for window in windows[:50]:
        classifier.probabilities(window[None])
    latencies = []
    for window in windows:
        started = time.perf_counter()
        classifier.probabilities(window[None])
        latencies.append((time.perf_counter() - started) * 1e3)
    torch.set_num_threads(2)
    batches = [windows[i : i + 256] for i in range(0, len(windows), 256)]
    classifier.probabilities(batches[0])
    started = time.perf_counter()
    for _ in range(5):
        for batch in batches:
            classifier.probabilities(batch)
    rate = 5 * len(windows) / (time.perf_counter() - started)
    p50, p99 = percentile(latencies, 50), percentile(latencies, 99)
    print(
        f"one window, one core: p50 {p50:.3f} ms, p99 {p99:.3f} ms; "
        f"batched on two threads: {rate:.0f} windows/s"
    )
    figures = {"p50_ms": round(p50, 3), "p99_ms": round(p99, 3), "windows_per_s": int(rate)}
    metrics_path = args.model.parent / "metrics.json"
    if metrics_path.is_file():
        test = json.loads(metrics_path.read_text())["test"]
        figures |= {"accuracy": test["accuracy"], "receive_accuracy": test["receive_accuracy"]}
        print(
            f"held-out accuracy {test['accuracy']:.4f}, receive-vs-not "
            f"{test['receive_accuracy']:.4f} ({test['windows']} windows)"
        )
    result(**figures)


if __name__ == "__main__":
    main()
