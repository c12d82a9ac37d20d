"""``python -m sim`` (``handover world``): the simulated lab as a service; its flags."""

import sys

import sim.world as world_module
from common.objects import CATALOGUE, DEFAULT_OBJECT
from common.process import parse_service_arguments, service_argument_parser
from sim.scene import HAND_MODELS
from sim.world import World


def _size(text: str) -> tuple[int, int] | None:
    if text == "none":
        return None
    width, _, height = text.partition("x")
    return int(width), int(height)


def main(argv: list[str] | None = None) -> int:
    parser = service_argument_parser("world", (world_module.__doc__ or "").split("\n\n")[0])
    parser.add_argument("--camera", default="424x240", help="WIDTHxHEIGHT, or none")
    parser.add_argument("--camera-rate", type=float, default=30.0)
    parser.add_argument("--feedback-rate", type=float, default=1000.0, help="arm feedback (Hz)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--free-run", action="store_true", help="not paced to the wall clock")
    parser.add_argument(
        "--speed", type=float, default=1.0, help="the world's pace against the wall clock (≤ 1)"
    )
    parser.add_argument(
        "--object",
        choices=list(CATALOGUE),
        default=DEFAULT_OBJECT,
        help="what the robot holds out (give the gripper the same --object)",
    )
    parser.add_argument(
        "--hand-model",
        choices=HAND_MODELS,
        default="capsules",
        help="the receiver's hand: capsules, or the human-shaped mesh (cylinders only)",
    )
    parser.add_argument(
        "--looks",
        choices=("plain", "random"),
        default="plain",
        help="plain: the thesis's lab; random: each trial its own look (sim/looks.py)",
    )
    parser.add_argument(
        "--vary-hands",
        action="store_true",
        help="each trial's hand shaped at random, and with --looks random some gloved",
    )
    args, robots, settings = parse_service_arguments(parser, argv)
    if len(robots) != 1:
        parser.error("one world simulates one robot")
    try:
        world = World(
            robots[0],
            settings,
            camera_size=_size(args.camera),
            camera_rate=args.camera_rate,
            feedback_rate=args.feedback_rate,
            seed=args.seed,
            free_run=args.free_run,
            speed=args.speed,
            held=args.object,
            hand_model=args.hand_model,
            random_looks=args.looks == "random",
            vary_hands=args.vary_hands,
        )
    except ValueError as error:
        parser.error(str(error))
    return world.run()


if __name__ == "__main__":
    sys.exit(main())
