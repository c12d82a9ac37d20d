"""``handover dataset <model>`` and ``handover train <model>``: each model's own tool."""

import importlib
import sys

# verb → model → the module whose main() does it.
TABLE: dict[str, dict[str, str]] = {
    "dataset": {
        "torque": "services.torque_classifier.dataset",
        "fingertips": "tools.fingertip_dataset",
    },
    "train": {
        "torque": "services.torque_classifier.train",
        "fingertips": "services.fingertip_detector.train",
    },
}


def run(verb: str, argv: list[str] | None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    models = TABLE[verb]
    if not argv or argv[0] not in models:
        print(f"usage: handover {verb} {{{'|'.join(models)}}} …", file=sys.stderr)
        return 2
    return int(importlib.import_module(models[argv[0]]).main(argv[1:]) or 0)
