"""``handover``: one entry point for every service and tool.

``handover <command> --help`` describes each. Services are the folders of ``services/``
(and the simulated world of ``sim/``); each also runs as ``python -m services.<name>``.
Modules load lazily, so a tool never pays for torch or MuJoCo it does not use.
"""

import importlib
import sys

# command → (module with main(argv), one-line help)
TOOLS: dict[str, tuple[str, str]] = {
    "router": ("tools.router", "Zenoh router (the hub services connect to)"),
    "record": ("tools.recorder", "record handover/** to an MCAP file"),
    "replay": ("tools.replay", "republish an MCAP recording with its timing"),
    "up": ("tools.launcher", "start the router and every service, supervise, stop on Ctrl-C"),
    "status": ("tools.status", "every service's status and liveliness in a table"),
    "health": ("tools.health", "exit 0 when a service answers its status (healthchecks)"),
    "secure": ("tools.secure", "write a secure profile: TLS, logins, access control"),
    "foxglove": ("tools.foxglove_view", "serve the live pipeline to Foxglove (WebSocket)"),
    "export": ("tools.export", "rewrite a recording as JSON channels Foxglove opens"),
    "echo": ("tools.echo", "print decoded messages of a key expression"),
    "chaos": ("tools.chaos", "SIGKILL pipeline processes mid-trial; score safety and recovery"),
    "fuzz": ("tools.fuzz", "send payloads every input must refuse, then tally the services"),
    "loadgen": ("tools.loadgen", "synthetic joint-state and camera traffic for N robots"),
    "dataset": ("tools.dataset", "build a training set from recorded trials"),
    "train": ("tools.train", "train a model on a dataset"),
    "collect": ("tools.collect", "record labelled trials (live, or the batch torque dataset)"),
    "experiment": ("tools.experiment", "the thesis's study on the simulated lab"),
    "actions": ("tools.actions", "varied-lab trials: training windows, scored evaluations"),
    "emulate": (
        "tools.emulate",
        "real devices' protocols over the simulated world: the SDH, its DSACON32m, the Gen3's "
        "camera, a ROS 2 arm",
    ),
    "ros2-publish": (
        "tools.ros2_publish",
        "republish decisions and gripper commands as ROS 2 messages (rmw_zenoh)",
    ),
    "scenarios": (
        "tools.scenarios",
        "adversarial handovers through the real classifier and fusion",
    ),
}

# The pipeline's processes, in start order: command → (package with __main__, one-line help).
SERVICES: dict[str, tuple[str, str]] = {
    "world": ("sim", "the simulated lab (MuJoCo): arm, hand, bottle, receiver, camera"),
    "robot_bridge": ("services.robot_bridge", "an arm and a camera: joint states and frames"),
    "gripper": ("services.gripper", "a hand (the Schunk SDH): grasp, release, tactile"),
    "torque_classifier": ("services.torque_classifier", "receiver action from torques"),
    "fingertip_detector": ("services.fingertip_detector", "fingertips and grasp rule"),
    "fusion": ("services.fusion", "the release controller"),
}


def usage() -> str:
    lines = ["usage: handover <command> [options]", "", "tools:"]
    lines += [f"  {name:<20} {text}" for name, (_, text) in TOOLS.items()]
    lines += ["", "services:"]
    lines += [f"  {name:<20} {text}" for name, (_, text) in SERVICES.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    command, rest = argv[0], argv[1:]
    if command in TOOLS:
        module = importlib.import_module(TOOLS[command][0])
        return int(module.main(rest) or 0)
    if command in SERVICES:
        package, _ = SERVICES[command]
        module = importlib.import_module(f"{package}.__main__")
        return int(module.main(rest) or 0)
    print(f"handover: unknown command {command!r}\n\n{usage()}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
