"""``handover robot_bridge`` / ``python -m services.robot_bridge``."""

import os
import sys

import services.robot_bridge as package
from common.service import parse_service_arguments, service_argument_parser
from services.robot_bridge.backends import BackendError, check_kortex_available
from services.robot_bridge.bridge import RobotBridge


def main(argv: list[str] | None = None) -> int:
    parser = service_argument_parser("robot_bridge", (package.__doc__ or "").split("\n\n")[0])
    parser.add_argument("--backend", choices=("sim", "kortex"), default="sim")
    parser.add_argument("--rate", type=float, default=40.0, help="joint states (Hz, ≤ 1000)")
    parser.add_argument("--kortex-ip", default=os.environ.get("KORTEX_IP", "192.168.1.10"))
    parser.add_argument("--kortex-user", default=os.environ.get("KORTEX_USER", "admin"))
    parser.add_argument("--kortex-password", default=os.environ.get("KORTEX_PASSWORD", "admin"))
    args, robots, settings = parse_service_arguments(parser, argv)
    if len(robots) != 1:
        parser.error("one bridge serves one arm")
    if not 0 < args.rate <= 1000:
        parser.error("--rate must be in (0, 1000] Hz")
    try:
        if args.backend == "kortex":
            check_kortex_available()
    except BackendError as error:
        print(f"handover robot_bridge: {error}", file=sys.stderr)
        return 2
    bridge = RobotBridge(
        robots[0],
        settings,
        backend=args.backend,
        rate_hz=args.rate,
        kortex={
            "ip": args.kortex_ip,
            "username": args.kortex_user,
            "password": args.kortex_password,
        },
    )
    try:
        return bridge.run()
    except BackendError as error:
        print(f"handover robot_bridge: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
