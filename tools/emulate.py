"""``handover emulate sdh|dsacon|gen3-vision|ros2-arm``: real devices' protocols over the
simulated world.

Each serves one device of the real SDH on a pseudo-terminal (``--on pty``, the default; its
device path is printed, and linked at ``--link PATH`` if given) or on TCP (``--on
tcp:HOST:PORT``), driven by the simulated world of ``--robot`` (``handover world``, on the
Zenoh router this connects to):

- ``sdh``: the SDH's ASCII line protocol at 115200 baud (HARDWARE.md §1), each line carried
  to the world's hand and its reply back, and SDHLibrary's binary form of ``v``, ``pos``,
  ``p``, ``ilim`` and ``power``, answered in kind;
- ``dsacon``: the DSACON32m tactile controller's binary protocol (HARDWARE.md §2) over the
  world's pads: ``--pad-cells`` sets the size each matrix reports (the world's 13 × 6 pads
  are sampled onto it), ``--boot-s`` the controller's start-up (it answers nothing until
  then), ``--corrupt-every N`` spoils one frame's CRC in N.

- ``gen3-vision``: the Gen3 vision module's RTSP server (``--on tcp:HOST:PORT``, the RTSP
  port; sim/gen3_vision.py): ``/color`` as H.264, ``/depth`` as GRAY16_LE from a depth
  sensor of its own beside the colour one (``--depth-size``), and its calibration written
  to ``--calibration PATH``.
- ``ros2-arm``: the arm as a ROS 2 arm (a Gen3 under ros2_kortex): its joint states as
  ``sensor_msgs/JointState`` on rmw_zenoh's keys (sim/ros2_arm.py), ``--ros-domain``,
  ``--ros-topic``, ``--ros-joints`` and ``--rate`` as the driver's, and the world's wrist
  F/T sensor as ``geometry_msgs/WrenchStamped`` on ``--ros-wrench-topic``, on the ROS
  router of ``--ros-connect`` (or on the world's).

Then the real paths run against them: ``handover gripper --hand sdh --port PATH
--tactile-port PATH``; ``handover robot_bridge --camera kortex --kortex-ip HOST
--kortex-rtsp-port PORT --kortex-calibration PATH``; ``handover robot_bridge --arm ros2``.
Runs until SIGTERM or Ctrl-C.
"""

import argparse
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np

from common.logs import add_logging_arguments, setup_logging
from common.process import install_stop_signals, wait_for_stop
from common.registry import BackendError
from common.schemas import JOINT_NAMES
from common.session import (
    ZenohSettings,
    add_zenoh_arguments,
    close_session,
    exit_unless_closed,
    open_session,
    settings_from_args,
)
from services.gripper.sdh import SdhClient, SdhError, ZenohLineTransport
from services.robot_bridge.cameras import SimCamera
from services.robot_bridge.registration import Pinhole
from sim.emulators import DsaconEmulator, Emulator, SdhLineEmulator, Served
from sim.gen3_vision import Gen3VisionEmulator
from sim.ros2_arm import WRENCH_TOPIC, Ros2ArmEmulator


def _size(text: str, most: int) -> tuple[int, int]:
    x, sep, y = text.lower().partition("x")
    if not sep or not x.isdigit() or not y.isdigit() or not 0 < int(x) * int(y) <= most:
        raise argparse.ArgumentTypeError(f"a size is WxH (6x13, 480x270), not {text!r}")
    return int(x), int(y)


def _cells(text: str) -> tuple[int, int]:
    return _size(text, 1024)  # a pad's cells


def _pixels(text: str) -> tuple[int, int]:
    return _size(text, 1920 * 1080)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="handover emulate", description=__doc__)
    parser.add_argument("device", choices=("sdh", "dsacon", "gen3-vision", "ros2-arm"))
    parser.add_argument("--robot", default="gen3", help="the simulated world's robot")
    parser.add_argument("--on", default="pty", help="pty, or tcp:HOST:PORT")
    parser.add_argument("--link", type=Path, help="a symlink to the pty's device (with --on pty)")
    parser.add_argument("--pad-cells", type=_cells, default=(6, 13), help="dsacon: XxY cells")
    parser.add_argument("--boot-s", type=float, default=0.0, help="dsacon: start-up time (s)")
    parser.add_argument("--corrupt-every", type=int, default=0, help="dsacon: 1 bad CRC in N")
    parser.add_argument(
        "--depth-size", type=_pixels, default=(480, 270), help="gen3-vision: WxH of its depth"
    )
    parser.add_argument("--calibration", type=Path, help="gen3-vision: write it here (JSON)")
    parser.add_argument("--ros-domain", type=int, default=0, help="ros2-arm: the domain id")
    parser.add_argument("--ros-topic", default="/joint_states", help="ros2-arm: the topic")
    parser.add_argument(
        "--ros-joints", default=",".join(JOINT_NAMES), help="ros2-arm: joint_1 … joint_7's names"
    )
    parser.add_argument("--ros-connect", default="", help="ros2-arm: the ROS router (tcp/H:P)")
    parser.add_argument("--rate", type=float, default=100.0, help="ros2-arm: joint states (Hz)")
    parser.add_argument(
        "--ros-wrench-topic",
        default=WRENCH_TOPIC,
        help="ros2-arm: the wrist F/T sensor's WrenchStamped topic (empty: none)",
    )
    add_zenoh_arguments(parser)
    add_logging_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_format, args.log_level)
    if args.link is not None and args.on != "pty":
        parser.error("--link names a pty's device: use it with --on pty")
    stop = threading.Event()
    install_stop_signals(stop)
    try:
        session = open_session(settings_from_args(args), stop)
    except ConnectionError as error:
        print(f"handover emulate: {error}", file=sys.stderr)
        return 2
    if args.device == "ros2-arm":
        return _serve_ros2_arm(args, session, stop)
    world = SdhClient(ZenohLineTransport(session, args.robot))

    def exchange(line: str) -> str | None:
        try:
            return world.transport.exchange(line)
        except SdhError:
            return None  # no world: the hand is silent, as one without power

    def pads() -> np.ndarray | None:
        try:
            return world.tactile()
        except SdhError:
            return None

    if args.device == "gen3-vision":
        return _serve_vision(args, session, stop)
    emulator: Emulator
    if args.device == "sdh":
        emulator = SdhLineEmulator(exchange)
    else:
        emulator = DsaconEmulator(
            pads, cells=args.pad_cells, boot_s=args.boot_s, corrupt_every=args.corrupt_every
        )
    try:
        served = Served(emulator, args.on, args.link)
    except (OSError, ValueError) as error:
        print(f"handover emulate: cannot serve on {args.on}: {error}", file=sys.stderr)
        exit_unless_closed(close_session(session), 2)
        return 2
    print(f"emulating the {args.device} of {args.robot} on {served.path}", flush=True)
    wait_for_stop(stop)
    served.close()
    if args.link is not None:
        args.link.unlink(missing_ok=True)
    exit_unless_closed(close_session(session))
    return 0


def _serve_ros2_arm(args: argparse.Namespace, session: Any, stop: threading.Event) -> int:
    names = [name.strip() for name in args.ros_joints.split(",") if name.strip()]
    ros = session
    try:
        if args.ros_connect:
            ros = open_session(ZenohSettings(connect=[args.ros_connect], connect_timeout_s=30))
        emulator = Ros2ArmEmulator(
            session, ros, args.robot, args.ros_domain, args.ros_topic, names, args.rate,
            args.ros_wrench_topic,
        )  # fmt: skip
    except (ConnectionError, ValueError) as error:
        print(f"handover emulate: {error}", file=sys.stderr)
        exit_unless_closed(close_session(session), 2)
        return 2
    print(f"emulating the ros2-arm of {args.robot} on {emulator.publisher.key}", flush=True)
    wait_for_stop(stop)
    emulator.close()
    if ros is not session:
        close_session(ros)
    exit_unless_closed(close_session(session))
    return 0


def _serve_vision(args: argparse.Namespace, session: Any, stop: threading.Event) -> int:
    if not args.on.startswith("tcp:") or not args.on.rpartition(":")[2].isdigit():
        print("handover emulate: gen3-vision serves RTSP on tcp:HOST:PORT", file=sys.stderr)
        exit_unless_closed(close_session(session), 2)
        return 2
    camera = SimCamera(session, args.robot)
    latest: dict[str, tuple[int, np.ndarray]] = {}
    camera.start(
        lambda stamp, rgb: latest.__setitem__("color", (stamp, rgb)),
        lambda stamp, mm: latest.__setitem__("depth", (stamp, mm)),
        lambda source, reason: None,
    )

    def frames() -> tuple[np.ndarray, np.ndarray] | None:
        color, depth = latest.get("color"), latest.get("depth")
        if color is None or depth is None or color[0] != depth[0]:
            return None  # one instant's pair only
        return color[1], depth[1]

    intrinsics = camera.intrinsics()
    while intrinsics is None and not stop.wait(0.5):  # the world may still be starting
        intrinsics = camera.intrinsics()
    if intrinsics is None:
        exit_unless_closed(close_session(session))
        return 0
    color = Pinhole(
        int(intrinsics["width"]), int(intrinsics["height"]), intrinsics["fx"],
        intrinsics["fy"], intrinsics["cx"], intrinsics["cy"],
    )  # fmt: skip
    host, _, port = args.on[4:].rpartition(":")
    try:
        emulator = Gen3VisionEmulator(frames, color, args.depth_size, int(port), host)
    except BackendError as error:
        print(f"handover emulate: {error}", file=sys.stderr)
        exit_unless_closed(close_session(session), 2)
        return 2
    if args.calibration is not None:
        emulator.write_calibration(args.calibration)
    print(
        f"emulating the gen3-vision of {args.robot} on rtsp://127.0.0.1:{emulator.port}", flush=True
    )
    wait_for_stop(stop)
    emulator.close()
    camera.close()
    exit_unless_closed(close_session(session))
    return 0


if __name__ == "__main__":
    sys.exit(main())
