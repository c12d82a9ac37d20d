"""``handover torque_classifier`` / ``python -m services.torque_classifier``."""

import sys
from pathlib import Path

import services.torque_classifier as package
from common.service import parse_service_arguments, service_argument_parser
from services.torque_classifier.service import (
    DEFAULT_EARLY_MODEL,
    DEFAULT_MODEL,
    TorqueClassifier,
)


def main(argv: list[str] | None = None) -> int:
    parser = service_argument_parser("torque_classifier", (package.__doc__ or "").split("\n\n")[0])
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    parser.add_argument(
        "--early-model",
        type=Path,
        default=DEFAULT_EARLY_MODEL,
        help="early-decision model (handover train torque --early)",
    )
    parser.add_argument("--no-early", action="store_true", help="decide on full windows only")
    parser.add_argument("--epsilon", type=float, default=None, help="onset threshold (N·m/s)")
    args, robots, settings = parse_service_arguments(parser, argv)
    if not args.model.is_file():
        parser.error(f"no model at {args.model} (train one: handover train torque)")
    early = None if args.no_early or not args.early_model.is_file() else args.early_model
    service = TorqueClassifier(
        robots, settings, model_path=args.model, early_model_path=early, epsilon=args.epsilon
    )
    return service.run()


if __name__ == "__main__":
    sys.exit(main())
