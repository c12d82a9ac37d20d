"""``handover fingertip_detector`` / ``python -m services.fingertip_detector``."""

import sys
from pathlib import Path

import torch

import services.fingertip_detector as package
from common.objects import CATALOGUE, DEFAULT_OBJECT
from common.process import parse_service_arguments, service_argument_parser
from common.vocabulary import Grasp
from services.fingertip_detector.detector import DEFAULT_MODEL, DETECTORS
from services.fingertip_detector.landmarker import LandmarkerError
from services.fingertip_detector.service import GRASPS, PAIR_TOLERANCE_MS, FingertipService


def main(argv: list[str] | None = None) -> int:
    parser = service_argument_parser("fingertip_detector", (package.__doc__ or "").split("\n\n")[0])
    parser.add_argument(
        "--detector",
        choices=DETECTORS,
        default="ssd",
        help="ssd: the trained SSD (--model); mediapipe: MediaPipe's hand landmarker, trained "
        "on real hands (bash scripts/setup --mediapipe)",
    )
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL, help="the SSD's weights")
    parser.add_argument(
        "--grasp",
        choices=[str(g) for g in GRASPS],
        default=Grasp.POWER,
        help="how the hand holds the object until gripper/state says (sets the object's planes)",
    )
    parser.add_argument(
        "--object",
        choices=list(CATALOGUE),
        default=DEFAULT_OBJECT,
        help="what the hand holds until gripper/state says (sets the object's planes)",
    )
    parser.add_argument("--pair-tolerance-ms", type=float, default=PAIR_TOLERANCE_MS)
    parser.add_argument("--score-threshold", type=float, default=None)
    parser.add_argument("--debug-image", action="store_true", help="also publish fingertips/debug")
    parser.add_argument("--threads", type=int, default=1, help="torch threads for inference")
    args, robots, settings = parse_service_arguments(parser, argv)
    if args.detector == "ssd" and not args.model.is_file():
        parser.error(f"no model at {args.model} (train one: handover train fingertips)")
    torch.set_num_threads(max(1, args.threads))
    try:
        service = FingertipService(
            robots,
            settings,
            model_path=args.model,
            detector=args.detector,
            grasp=args.grasp,
            held=args.object,
            pair_tolerance_ms=args.pair_tolerance_ms,
            debug_image=args.debug_image,
            score_threshold=args.score_threshold,
        )
    except LandmarkerError as error:
        print(f"handover fingertip_detector: {error}", file=sys.stderr)
        return 2
    return service.run()


if __name__ == "__main__":
    sys.exit(main())
