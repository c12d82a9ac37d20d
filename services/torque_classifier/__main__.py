"""``handover torque_classifier`` / ``python -m services.torque_classifier``."""

import sys
from pathlib import Path

import torch

import services.torque_classifier as package
from common.motion import SETTLE_S, SPAN_S, THRESHOLD_RAD_S, MotionRule
from common.process import parse_service_arguments, service_argument_parser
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
    parser.add_argument(
        "--onset-scale",
        type=float,
        default=1.0,
        help="multiply the model's onset thresholds (above 1: fewer, later onsets)",
    )
    parser.add_argument(
        "--motion-threshold",
        type=float,
        default=THRESHOLD_RAD_S,
        help="rad/s: the arm moves while a joint's mean velocity over --motion-span exceeds "
        "it, and no receive estimate is published then (common/motion.py)",
    )
    parser.add_argument("--motion-span", type=float, default=SPAN_S, help="seconds")
    parser.add_argument(
        "--motion-settle", type=float, default=SETTLE_S, help="seconds still after a move"
    )
    parser.add_argument(
        "--wrench-topic",
        action="store_true",
        help="cut windows from handover/{robot}/wrench (a wrist F/T sensor's Wrench/1) "
        "rather than from joint torques; needs a wrench model",
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads for inference (one window is too small to share; more threads "
        "only wait on each other when the cores are busy)",
    )
    args, robots, settings = parse_service_arguments(parser, argv)
    if not args.model.is_file():
        parser.error(f"no model at {args.model} (train one: handover train torque)")
    torch.set_num_threads(max(1, args.threads))
    early = None if args.no_early or not args.early_model.is_file() else args.early_model
    service = TorqueClassifier(
        robots,
        settings,
        model_path=args.model,
        early_model_path=early,
        onset_scale=args.onset_scale,
        motion_rule=MotionRule(args.motion_threshold, args.motion_span, args.motion_settle),
        wrench_topic=args.wrench_topic,
    )
    return service.run()


if __name__ == "__main__":
    sys.exit(main())
