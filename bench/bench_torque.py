"""torque_classifier: inference latency and throughput, accuracy of a model on its test set.

Per window: one window at a time on one core (torch set to one thread), p50/p99 over
--windows calls (target p99 ≤ 2 ms). Batched: batches of 256 on two threads, windows per
second (target ≥ 2000). Accuracy: the model's held-out report from its metrics.json,
if one lies beside it. Prefixes: an early model (``--early-model``) on each act's prefixes
from ``MIN_PREFIX`` samples to the full window, one core, the time per prefix through torch
(every prefix computed whole) and from a growing prefix (its new columns only:
services/torque_classifier/prefixes.py, what the service runs), p50 over ``--acts`` acts.

Run: .venv/bin/python -m bench.bench_torque [--model services/torque_classifier/models/fcn.pt]
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from bench._harness import percentile, result
from services.torque_classifier.model import MIN_PREFIX, Classifier
from services.torque_classifier.prefixes import GrowingPrefix
from services.torque_classifier.service import DEFAULT_EARLY_MODEL, DEFAULT_MODEL


def prefix_ms(early: Classifier, acts: int) -> tuple[float, float]:
    """The per-prefix time (p50 over acts, ms) of an act's prefixes: whole, then growing."""
    rng = np.random.default_rng(1)
    window, channels = early.config.window, len(early.config.joint_scale)
    growing = GrowingPrefix(early, window)
    whole_ms, growing_ms = [], []
    for _ in range(acts):
        act = np.cumsum(rng.normal(0.0, 1.0, (channels, window)), axis=1)
        prefixes = [(act - act[:, :1])[:, :length] for length in range(MIN_PREFIX, window + 1)]
        started = time.perf_counter()
        for prefix in prefixes:
            early.probabilities(prefix[None])
        whole_ms.append((time.perf_counter() - started) * 1e3 / len(prefixes))
        started = time.perf_counter()
        for prefix in prefixes:
            growing.probabilities(prefix)
        growing_ms.append((time.perf_counter() - started) * 1e3 / len(prefixes))
    return percentile(whole_ms, 50), percentile(growing_ms, 50)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    parser.add_argument("--windows", type=int, default=2000)
    parser.add_argument("--early-model", type=Path, default=DEFAULT_EARLY_MODEL)
    parser.add_argument("--acts", type=int, default=200)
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
    whole_ms, growing_ms = prefix_ms(Classifier.load(args.early_model), args.acts)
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
        f"batched on two threads: {rate:.0f} windows/s; an early model's prefix: "
        f"{whole_ms:.3f} ms whole, {growing_ms:.3f} ms growing"
    )
    figures = {"p50_ms": round(p50, 3), "p99_ms": round(p99, 3), "windows_per_s": int(rate)}
    figures |= {"prefix_whole_ms": round(whole_ms, 3), "prefix_growing_ms": round(growing_ms, 3)}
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
