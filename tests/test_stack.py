"""The compose stack, as users run it: image built, `docker-compose up`, decisions seen from the
host by a plain Zenoh client, a recording in the mounted folder, `docker-compose down`.

Needs root on a Debian host (``scripts/docker-build`` installs Docker from apt and makes the
base image with debootstrap when no registry is reachable). Skipped elsewhere, and with
``HANDOVER_SKIP_STACK=1``.
"""

import csv
import json
import os
import re
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest
import zenoh

from common import schemas
from common.mcap_io import read_recording
from common.session import ZenohSettings, open_session
from tests.conftest import free_port

ROOT = Path(__file__).resolve().parent.parent
IMAGE = "handover:latest"
STAGE = f"{IMAGE}-build"  # the build stage's tag (scripts/docker-build)
# A first build on a new machine installs Docker, debootstraps the base and builds every layer:
# about 15 min on a boot whose host stole a fifth of the CPU (2026-12-21), past the 900 s this
# allowed. The build's speed is not what these tests check; with cached layers it takes seconds.
BUILD_TIMEOUT_S = 1800
# The build, then the stack's own checks (about 6 min; up to 15 min on a slow host).
TEST_TIMEOUT_S = BUILD_TIMEOUT_S + 1200

pytestmark = [
    pytest.mark.timeout(TEST_TIMEOUT_S),
    pytest.mark.skipif(
        os.environ.get("HANDOVER_SKIP_STACK") == "1"
        or os.geteuid() != 0
        or shutil.which("apt-get") is None,
        reason="the compose stack needs root and apt (or HANDOVER_SKIP_STACK=1)",
    ),
]


def _compose() -> list[str]:
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    return ["docker", "compose"]


def _run(argv: list[str], env: dict[str, str], timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run(
        argv, cwd=ROOT, env=env, timeout=timeout, capture_output=True, text=True, check=False
    )


# Every long-running service of the compose file, the order they are killed in, and the key
# its status answers on.
KILLED = ("robot_bridge", "torque_classifier", "fingertip_detector", "gripper", "recorder")
STATUS_KEYS = {
    **{name: f"handover/gen3/status/{name}" for name in (*KILLED, "fusion", "world")},
    "recorder": "handover/recorder/status",
}


def _statuses(session: zenoh.Session, key: str) -> list[dict]:
    replies = [r.ok for r in session.get(key, timeout=1.0) if r.ok is not None]
    return [json.loads(r.payload.to_bytes()) for r in replies]


def _kill_and_wait_for_restart(
    compose: list[str], env: dict[str, str], service: str, session: zenoh.Session
) -> tuple[int, float]:
    """SIGKILL the service's process (the child of the container's init); time its return.

    A service is back when its status answers from a process younger than the kill; the
    router, when every service answers through it again (their sessions reconnected).
    """
    container = _run([*compose, "ps", "-q", service], env, 60).stdout.strip()
    init_pid = int(_run(["docker", "inspect", "-f", "{{.State.Pid}}", container], env, 60).stdout)
    children = Path(f"/proc/{init_pid}/task/{init_pid}/children").read_text().split()
    assert len(children) == 1, children
    os.kill(int(children[0]), signal.SIGKILL)
    killed = time.monotonic()
    while time.monotonic() - killed < 60:
        if service == "router":
            if all(_statuses(session, key) for key in STATUS_KEYS.values()):
                break
        else:
            uptimes = [s.get("uptime_s", 1e9) for s in _statuses(session, STATUS_KEYS[service])]
            if uptimes and min(uptimes) < time.monotonic() - killed:
                break
        time.sleep(0.2)
    back_s = round(time.monotonic() - killed, 2)
    count = _run(["docker", "inspect", "-f", "{{.RestartCount}}", container], env, 60)
    return int(count.stdout), back_s


# The compose projects these tests name (their pytest process's pid at the end).
PROJECT = re.compile(r"handover-(?:hw-)?test-(\d+)")


def take_down_stacks_of_killed_runs() -> list[str]:
    """Remove the containers, networks and volumes of the stacks an earlier run of these
    tests left when it was killed (its pid is gone): their restart policy brings them back
    with the Docker daemon, and they would load the host. Returns their projects."""
    env = dict(os.environ)
    listed = _run(
        ["docker", "ps", "-a", "--format", '{{.ID}} {{.Label "com.docker.compose.project"}}'],
        env,
        60,
    )
    left: dict[str, list[str]] = {}
    for line in listed.stdout.splitlines():
        container, _, project = line.partition(" ")
        owner = PROJECT.fullmatch(project)
        if owner and not Path(f"/proc/{owner.group(1)}").exists():
            left.setdefault(project, []).append(container)
    for project, containers in left.items():
        _run(["docker", "rm", "-f", *containers], env, 120)
        label = f"label=com.docker.compose.project={project}"
        for kind in ("network", "volume"):
            found = _run(["docker", kind, "ls", "-q", "--filter", label], env, 60).stdout.split()
            if found:
                _run(["docker", kind, "rm", *found], env, 60)
    return sorted(left)


@pytest.fixture(autouse=True, scope="module")
def _no_stack_of_a_killed_run() -> None:
    if shutil.which("docker") and _run(["docker", "info"], dict(os.environ), 60).returncode == 0:
        take_down_stacks_of_killed_runs()


def _built_image_and_recordings(tmp_path: Path) -> Path:
    """The image built (cached layers make it quick after the first), and a recordings folder;
    a rebuild that changed the image or its build stage removes the one it replaced (no
    dangling images)."""
    env = {**os.environ, "HANDOVER_IMAGE": IMAGE}

    def image_ids() -> dict[str, str]:
        """The image each tag (the image, its build stage) names, where there is one."""
        if not shutil.which("docker"):  # on a fresh machine docker-build installs it
            return {}
        found = {tag: _run(["docker", "image", "inspect", "-f", "{{.Id}}", tag], env, 60)
                 for tag in (IMAGE, STAGE)}  # fmt: skip
        return {tag: r.stdout.strip() for tag, r in found.items() if r.returncode == 0}

    replaced = image_ids()
    built = _run(["bash", "scripts/docker-build"], env, BUILD_TIMEOUT_S)
    assert built.returncode == 0, built.stdout[-3000:] + built.stderr[-3000:]
    now = image_ids()
    assert set(now) == {IMAGE, STAGE}, now
    for tag, before in replaced.items():
        if before != now[tag]:
            gone = _run(["docker", "image", "inspect", before], env, 60)
            assert gone.returncode != 0, f"{tag}'s former image {before} was left behind"
    recordings = tmp_path / "recordings"
    recordings.mkdir()
    return recordings


def test_the_compose_stack_decides_and_records(tmp_path: Path) -> None:
    began = time.monotonic()
    phases: dict[str, float] = {}

    def phase(name: str) -> None:
        phases[name] = round(time.monotonic() - began - sum(phases.values()), 1)

    port, recordings = free_port(), _built_image_and_recordings(tmp_path)
    phase("build")
    env = {
        **os.environ,
        "HANDOVER_IMAGE": IMAGE,
        "HANDOVER_PORT": str(port),
        "HANDOVER_RECORDINGS": str(recordings),
        "HANDOVER_SUBJECTS": "5",  # trials enough to outlast the kills
        "COMPOSE_PROJECT_NAME": f"handover-test-{os.getpid()}",
        "COMPOSE_PROFILES": "sim",
    }
    compose = _compose()
    decisions: list[schemas.ReleaseDecision] = []
    lock = threading.Lock()
    try:  # a failed start still takes the stack down
        up = _run([*compose, "up", "-d"], env, 300)
        assert up.returncode == 0, up.stdout[-3000:] + up.stderr[-3000:]
        phase("up")
        session = open_session(
            ZenohSettings(connect=[f"tcp/127.0.0.1:{port}"], connect_timeout_s=120)
        )
        try:

            def on_decision(sample) -> None:
                decision = schemas.decode(sample.payload.to_bytes(), schemas.ReleaseDecision)
                with lock:
                    decisions.append(decision)

            subscriber = session.declare_subscriber("handover/**/decision", on_decision)
            deadline = time.monotonic() + 600
            while time.monotonic() < deadline:
                with lock:
                    if any(d.release for d in decisions):
                        break
                time.sleep(1.0)
            ps = _run([*compose, "ps"], env, 60)
            logs = _run([*compose, "logs", "--tail", "30"], env, 60)
            assert any(d.release for d in decisions), ps.stdout + logs.stdout[-6000:]
            phase("first_release")
            # Crashes: each service's process is killed from the host, one after another,
            # the router among them. Compose's restart policy brings each container back,
            # and the trials still running get their releases.
            back: dict[str, float] = {}
            for service in (*KILLED, "router"):
                restarts, back[service] = _kill_and_wait_for_restart(compose, env, service, session)
                assert restarts == 1 and back[service] < 30, (service, restarts, back)
                phase(f"kill_{service}")
            restarts, back["fusion"] = _kill_and_wait_for_restart(compose, env, "fusion", session)
            assert restarts == 1 and back["fusion"] < 30, (restarts, back)
            with lock:  # the killed controller is gone: what comes now is the new one's
                before = len(decisions)
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline:
                with lock:
                    if any(d.release for d in decisions[before:]):
                        break
                time.sleep(0.5)
            with lock:
                after = decisions[before:]
            logs = _run([*compose, "logs", "--tail", "30", "fusion", "trials"], env, 60)
            assert any(d.release for d in after), logs.stdout[-6000:]
            phase("fusion_back_and_release")
            print("RESULT " + " ".join(f"compose_restart_{k}_s={v}" for k, v in back.items()))
            subscriber.undeclare()
        finally:
            session.close()
    finally:
        down = _run([*compose, "down", "--timeout", "20"], env, 180)
    phase("down")
    print("RESULT " + " ".join(f"stack_phase_{k}_s={v}" for k, v in phases.items()))
    assert down.returncode == 0, down.stderr[-2000:]
    files = sorted(recordings.glob("*.mcap"))
    assert files, f"no recording in {recordings}: {list(recordings.iterdir())}"
    keys = {message.key for message in read_recording(files[-1])}
    assert "handover/gen3/decision" in keys and "handover/gen3/joint_states" in keys
    assert sorted((recordings / "study").rglob("*.mcap")), "the trials service recorded no trial"


# compose.hardware.yaml as a lab runs it, with the simulated lab's emulators for the devices.
EMULATED = [
    "--env-file", "compose.emulated.env",
    "-f", "compose.yaml", "-f", "compose.hardware.yaml", "-f", "compose.emulated.yaml",
]  # fmt: skip


HARDWARE_SUBJECTS = 3


def _exited(compose: list[str], env: dict[str, str], service: str) -> bool:
    """Whether the service's container has run and exited."""
    container = _run([*compose, "ps", "-q", service], env, 60).stdout.strip()
    if not container:
        return False
    state = _run(["docker", "inspect", "-f", "{{.State.Status}}", container], env, 60)
    return state.stdout.strip() == "exited"


def _trial_reasons(recordings: Path) -> str:
    """Each trial's action, outcome and fusion's reason, from the trials service's CSV."""
    table = recordings / "study" / "trials.csv"
    if not table.exists():
        return f"no {table}\n"
    with table.open(newline="") as file:
        rows = list(csv.DictReader(file))
    return "".join(f"{r['action']}: {r['outcome']}: {r['reason']}\n" for r in rows)


def test_the_hardware_profile_hands_over_through_the_emulated_devices(tmp_path: Path) -> None:
    """The SDH and its DSACON32m on TCP, the Gen3's camera as RTSP, the arm as a ROS 2 arm:
    the real backends' code in the image, a release decided and the hand opened."""
    port, recordings = free_port(), _built_image_and_recordings(tmp_path)
    env = {
        key: value
        for key, value in os.environ.items()
        if key not in ("COMPOSE_PROFILES", "HANDOVER_SUBJECTS")  # the env file's, not ours
    }
    env.update(
        HANDOVER_IMAGE=IMAGE,
        HANDOVER_PORT=str(port),
        HANDOVER_RECORDINGS=str(recordings),
        # Three subjects: nine receiving acts, not the env file's three. On a loaded host the
        # emulated camera's frames can come too late for fusion to pair with a trigger, and
        # fusion rightly keeps holding then (2026-12-21 on CI: none of three released).
        HANDOVER_SUBJECTS=str(HARDWARE_SUBJECTS),
        COMPOSE_PROJECT_NAME=f"handover-hw-test-{os.getpid()}",
    )
    compose = [*_compose(), *EMULATED]
    decisions: list[schemas.ReleaseDecision] = []
    states: list[schemas.GripperState] = []
    try:  # a failed start still takes the stack down
        up = _run([*compose, "up", "-d"], env, 300)
        if up.returncode != 0:  # which service was unhealthy, and what it said
            ps = _run([*compose, "ps"], env, 60).stdout
            logs = _run([*compose, "logs", "--tail", "40"], env, 60).stdout
            raise AssertionError(up.stderr[-3000:] + ps + logs[-12000:])
        session = open_session(
            ZenohSettings(connect=[f"tcp/127.0.0.1:{port}"], connect_timeout_s=120)
        )
        try:
            session.declare_subscriber(
                "handover/gen3/decision",
                lambda s: decisions.append(schemas.decode(s.payload.to_bytes())),
            )
            session.declare_subscriber(
                "handover/gen3/gripper/state",
                lambda s: states.append(schemas.decode(s.payload.to_bytes())),
            )
            # Until a release, or until the trials service has exited: no release comes then.
            deadline, next_look = time.monotonic() + 900, 0.0
            while time.monotonic() < deadline and not any(d.release for d in decisions):
                time.sleep(0.2)
                if time.monotonic() > next_look:
                    if _exited(compose, env, "trials"):
                        time.sleep(2)  # the last trial's decision may still be on its way
                        break
                    next_look = time.monotonic() + 5
            at_release = len(states)
            bridge, gripper = (
                _statuses(session, STATUS_KEYS[name]) for name in ("robot_bridge", "gripper")
            )
            if not any(d.release for d in decisions):
                logs = _run([*compose, "logs", "--tail", "20"], env, 60)
                raise AssertionError(_trial_reasons(recordings) + logs.stdout[-6000:])
            assert bridge and bridge[0]["arm"] == "ros2" and bridge[0]["camera"] == "kortex", bridge
            assert bridge[0]["frames"]["depth"] > 0, bridge
            assert gripper and gripper[0]["hand"] == "sdh", gripper
            assert gripper[0]["tactile_link"]["frames"] > 0, gripper
            # The SDH held the object until the release was decided, and opened after it.
            held = [i for i, state in enumerate(states[:at_release]) if state.holding]
            assert held, states[-5:]

            def opened() -> bool:
                return any(not state.holding for state in states[held[-1] :])

            wait_deadline = time.monotonic() + 30
            while time.monotonic() < wait_deadline and not opened():
                time.sleep(0.5)
            assert opened(), states[-5:]
        finally:
            session.close()
    finally:
        down = _run([*compose, "down", "--volumes", "--timeout", "20"], env, 180)
    assert down.returncode == 0, down.stderr[-2000:]
