"""``handover train torque|fingertips``: train a model (see each one's --help)."""

import importlib
import sys

TRAINERS = {
    "torque": ("services.torque_classifier.train", None),
    "fingertips": (None, 5),
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in TRAINERS:
        print(f"usage: handover train {{{'|'.join(TRAINERS)}}} …", file=sys.stderr)
        return 2
    module, issue = TRAINERS[argv[0]]
    if module is None:
        print(f"handover train {argv[0]}: not built yet (issue {issue})", file=sys.stderr)
        return 2
    return int(importlib.import_module(module).main(argv[1:]) or 0)
