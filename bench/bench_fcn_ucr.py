"""Trust check: our FCN training code against a published table (Fawaz et al. 2019).

The same ``fit`` loop that trains the torque model, on the UCR/UEA datasets aeon ships
in its wheel (no download), with the paper's FCN protocol: filters 128/256/128 with kernels
8/5/3, Adam at 1e-3, batch min(n_train / 10, 16), 2000 epochs, the learning rate halved
when the training loss stalls for 50 epochs (down to 1e-4), and the epoch of lowest
training loss kept. Published accuracy (mean of 10 runs): GunPoint 1.000, ItalyPowerDemand
0.961 ± 0.003, BasicMotions 1.000. Target: within 2 points.

Run: .venv/bin/python -m bench.bench_fcn_ucr [--runs 3] [--epochs 2000] [--datasets …]
"""

import argparse
import time

import numpy as np
import torch

from bench._harness import result
from services.torque_classifier.model import Classifier, ModelConfig, arrange, build
from services.torque_classifier.training import fit

PUBLISHED = {"GunPoint": 1.000, "ItalyPowerDemand": 0.961, "BasicMotions": 1.000}


def load(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    from aeon.datasets import load_basic_motions, load_gunpoint, load_italy_power_demand

    loader = {
        "GunPoint": load_gunpoint,
        "ItalyPowerDemand": load_italy_power_demand,
        "BasicMotions": load_basic_motions,
    }[name]
    x_train, y_train = loader(split="train")
    x_test, y_test = loader(split="test")
    classes = sorted(set(y_train.tolist()))
    encode = np.vectorize(classes.index)
    return (x_train.astype(np.float32), encode(y_train), x_test.astype(np.float32), encode(y_test))


def run(name: str, seed: int, epochs: int) -> float:
    x_train, y_train, x_test, y_test = load(name)
    torch.manual_seed(seed)
    config = ModelConfig(
        layout="channels",
        labels=[str(c) for c in range(int(y_train.max()) + 1)],
        joint_scale=(x_train.std(axis=(0, 2)) + 1e-6).tolist(),
        window=x_train.shape[2],
        filters=(128, 256, 128),
        kernels=(8, 5, 3),
        name=f"fcn-{name}",
    )
    model = build(config)
    state: dict[str, torch.Tensor] = {}

    def keep(_epoch: int) -> None:
        state.update({k: v.detach().clone() for k, v in model.state_dict().items()})

    train_x = arrange(x_train, config)
    fit(
        model,
        train_x,
        torch.from_numpy(y_train),
        train_x,
        torch.from_numpy(y_train),
        epochs=epochs,
        batch=int(min(len(x_train) / 10, 16)),
        learning_rate=1e-3,
        seed=seed,
        select="train_loss",
        plateau=(0.5, 50, 1e-4),
        on_best=keep,
        quiet=True,
    )
    model.load_state_dict(state)
    predicted = Classifier(model, config).probabilities(x_test).argmax(axis=1)
    return float((predicted == y_test).mean())


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--epochs", type=int, default=2000)
    parser.add_argument("--datasets", default=",".join(PUBLISHED))
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    figures: dict[str, float] = {}
    for name in args.datasets.split(","):
        started = time.monotonic()
        scores = [run(name, seed, args.epochs) for seed in range(args.runs)]
        mean, spread = float(np.mean(scores)), float(np.std(scores))
        gap = (mean - PUBLISHED[name]) * 100
        print(
            f"{name:18s} accuracy {mean:.3f} ± {spread:.3f} over {args.runs} runs "
            f"(published {PUBLISHED[name]:.3f}; {gap:+.1f} points) "
            f"in {time.monotonic() - started:.0f} s"
        )
        figures[f"{name}_accuracy"] = round(mean, 4)
        figures[f"{name}_points_vs_published"] = round(gap, 1)
    result(**figures, runs=args.runs, epochs=args.epochs)


if __name__ == "__main__":
    main()
