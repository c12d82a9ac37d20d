"""``handover dataset <model>`` and ``handover train <model>``: each model's own tool."""

import importlib
import sys

# verb → model → the module whose main() does it, or the issue that will deliver it.
TABLE: dict[str, dict[str, str | int]] = {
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
    target = models[argv[0]]
    if isinstance(target, int):
        print(f"handover {verb} {argv[0]}: not built yet (issue {target})", file=sys.stderr)
        return 2
    return int(importlib.import_module(target).main(argv[1:]) or 0)
