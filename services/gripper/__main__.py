"""``handover gripper`` / ``python -m services.gripper``."""

import os
import sys

import zenoh

import services.gripper as package
from common.service import parse_service_arguments, service_argument_parser
from services.gripper.sdh import SdhClient, SdhError, SerialLineTransport, ZenohLineTransport
from services.gripper.service import Gripper


def main(argv: list[str] | None = None) -> int:
    parser = service_argument_parser("gripper", (package.__doc__ or "").split("\n\n")[0])
    parser.add_argument("--backend", choices=("sim", "sdh"), default="sim")
    parser.add_argument("--port", default=os.environ.get("SDH_PORT", "/dev/ttyUSB0"))
    parser.add_argument("--baudrate", type=int, default=115200)
    args, robots, settings = parse_service_arguments(parser, argv)
    if len(robots) != 1:
        parser.error("one gripper service drives one hand")
    robot = robots[0]

    def client(session: zenoh.Session) -> SdhClient:
        if args.backend == "sim":
            return SdhClient(ZenohLineTransport(session, robot))
        return SdhClient(SerialLineTransport(args.port, args.baudrate))

    try:
        return Gripper(robot, settings, client_factory=client).run()
    except SdhError as error:
        print(f"handover gripper: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
