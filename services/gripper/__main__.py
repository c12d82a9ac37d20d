"""``handover gripper`` / ``python -m services.gripper``."""

import logging
import sys

import zenoh

import services.gripper as package
from common.objects import CATALOGUE, DEFAULT_OBJECT
from common.process import parse_service_arguments, service_argument_parser
from services.gripper.hands import HANDS, Hand, HandContext
from services.gripper.sdh import SdhError
from services.gripper.service import Gripper

log = logging.getLogger("handover.gripper")


def main(argv: list[str] | None = None) -> int:
    parser = service_argument_parser("gripper", (package.__doc__ or "").split("\n\n")[0])
    parser.add_argument(
        "--backend",
        choices=HANDS.names(),
        help="deprecated (one release): the same as --hand",
    )
    HANDS.add_arguments(parser, default="sim")
    parser.add_argument(
        "--object",
        choices=list(CATALOGUE),
        default=DEFAULT_OBJECT,
        help="what the hand is given to hold (said on gripper/state: it sets the fingertip "
        "detector's object planes)",
    )
    args, robots, settings = parse_service_arguments(parser, argv)
    if len(robots) != 1:
        parser.error("one gripper service drives one hand")
    robot = robots[0]
    if args.backend is not None:
        log.warning("--backend is deprecated: use --hand %s", args.backend)
        args.hand = args.backend
    try:
        hand_settings = HANDS.settings_from(args.hand, args)
    except (ValueError, TypeError) as error:
        parser.error(str(error))

    def hand(session: zenoh.Session) -> Hand:
        return HANDS.create(args.hand, hand_settings, HandContext(session, robot))

    try:
        return Gripper(
            robot, settings, hand_factory=hand, hand_name=args.hand, held=args.object
        ).run()
    except SdhError as error:
        print(f"handover gripper: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
