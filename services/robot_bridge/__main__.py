"""``handover robot_bridge`` / ``python -m services.robot_bridge``."""

import logging
import sys

import services.robot_bridge as package
from common.process import parse_service_arguments, service_argument_parser
from common.registry import BackendError
from services.robot_bridge.arms import ARMS
from services.robot_bridge.bridge import RobotBridge
from services.robot_bridge.cameras import CAMERAS

log = logging.getLogger("handover.robot_bridge")


def main(argv: list[str] | None = None) -> int:
    parser = service_argument_parser("robot_bridge", (package.__doc__ or "").split("\n\n")[0])
    parser.add_argument("--rate", type=float, default=40.0, help="joint states (Hz, ≤ 1000)")
    parser.add_argument(
        "--backend",
        choices=sorted(set(ARMS.names()) & set(CAMERAS.names())),
        help="deprecated (one release): sets --arm and --camera together",
    )
    ARMS.add_arguments(parser, default="sim")
    CAMERAS.add_arguments(parser, default="sim")
    args, robots, settings = parse_service_arguments(parser, argv)
    if len(robots) != 1:
        parser.error("one bridge serves one arm")
    if not 0 < args.rate <= 1000:
        parser.error("--rate must be in (0, 1000] Hz")
    if args.backend is not None:
        log.warning("--backend is deprecated: use --arm %s --camera %s", args.backend, args.backend)
        args.arm = args.camera = args.backend
    try:
        arm_settings = ARMS.settings_from(args.arm, args)
        camera_settings = CAMERAS.settings_from(args.camera, args)
    except (ValueError, TypeError) as error:
        parser.error(str(error))
    try:
        ARMS.check(args.arm)
        CAMERAS.check(args.camera)
        bridge = RobotBridge(
            robots[0],
            settings,
            arm=args.arm,
            camera=args.camera,
            rate_hz=args.rate,
            arm_settings=arm_settings,
            camera_settings=camera_settings,
        )
        return bridge.run()
    except BackendError as error:
        print(f"handover robot_bridge: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
