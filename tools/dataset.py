"""``handover dataset torque|fingertips``: build a training set (see each one's --help)."""

import importlib
import sys

BUILDERS = {
    "torque": ("services.torque_classifier.dataset", None),
    "fingertips": (None, 5),
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in BUILDERS:
        print(f"usage: handover dataset {{{'|'.join(BUILDERS)}}} …", file=sys.stderr)
        return 2
    module, issue = BUILDERS[argv[0]]
    if module is None:
        print(f"handover dataset {argv[0]}: not built yet (issue {issue})", file=sys.stderr)
        return 2
    return int(importlib.import_module(module).main(argv[1:]) or 0)
