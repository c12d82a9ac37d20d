"""Real things for tests: a Zenoh router on a free loopback port, handover processes."""

import gc
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from common import schemas
from common.mcap_io import read_recording
from common.session import ZenohSettings, open_session
from tools.launcher import free_port as free_port  # the tests import it from here

ROOT = Path(__file__).resolve().parent.parent
# The simulated lab's sensor noise per joint (sim/lab.py): the wrist's is a third of the rest.
NOISE_NM = np.array([0.06, 0.06, 0.05, 0.05, 0.02, 0.02, 0.02])


@pytest.fixture(autouse=True)
def _collector_unfrozen() -> Iterator[None]:
    """A service started in the test process freezes what is alive (Service.start): the
    next test starts with the collector as it was, not with this one's objects frozen."""
    yield
    gc.unfreeze()


def quiet_torques(samples: int = 180, seed: int = 0) -> np.ndarray:
    """Joint torques at rest with the simulated lab's sensor noise (N·m, samples × 7)."""
    return np.random.default_rng(seed).normal(0.0, NOISE_NM, (samples, 7))


def wait_for(predicate: Callable[[], Any], timeout: float = 10.0, every: float = 0.05) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f"condition not met within {timeout} s")
        time.sleep(every)


class Proc:
    """A handover subprocess with its output in a log file."""

    def __init__(
        self,
        args: list[str],
        log_path: Path,
        env: dict[str, str] | None = None,
        prefix: list[str] | None = None,  # e.g. ["ip", "netns", "exec", NAME]: it execs
    ):
        self.args = args
        self.log_path = log_path
        self._log = open(log_path, "wb")  # noqa: SIM115
        self.popen = subprocess.Popen(
            [*(prefix or []), sys.executable, "-m", "tools.cli", *args],
            cwd=ROOT,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
        )

    def output(self) -> str:
        return self.log_path.read_text(errors="replace")

    def alive(self) -> bool:
        return self.popen.poll() is None

    def terminate(self, timeout: float = 10.0) -> int:
        if self.alive():
            self.popen.send_signal(signal.SIGTERM)
        try:
            return self.popen.wait(timeout)
        finally:
            self._log.close()

    def kill(self) -> int:
        self.popen.kill()
        code = self.popen.wait(10)
        self._log.close()
        return code


@pytest.fixture
def spawn(tmp_path: Path) -> Iterator[Callable[..., Proc]]:
    procs: list[Proc] = []

    def start(
        *args: str, env: dict[str, str] | None = None, prefix: list[str] | None = None
    ) -> Proc:
        proc = Proc(list(args), tmp_path / f"proc{len(procs)}-{args[0]}.log", env, prefix)
        procs.append(proc)
        return proc

    yield start
    for proc in reversed(procs):
        if proc.alive():
            proc.popen.kill()
            proc.popen.wait(10)


def wait_listening(proc: Proc, port: int, host: str = "127.0.0.1", timeout: float = 15.0) -> None:
    """Until ``proc`` (a router) accepts TCP connections on host:port; fails if it exits."""

    def accepting() -> bool:
        assert proc.alive(), proc.output()
        with socket.socket() as sock:
            sock.settimeout(0.5)
            return sock.connect_ex((host, port)) == 0

    wait_for(accepting, timeout)


@pytest.fixture
def router(spawn: Callable[..., Proc]) -> str:
    """A real Zenoh router (``handover router``) on a free loopback port."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    wait_listening(spawn("router", "--listen", endpoint), port)
    return endpoint


@pytest.fixture
def client(router: str) -> Iterator[zenoh.Session]:
    session = open_session(ZenohSettings(connect=[router], connect_timeout_s=10))
    yield session
    session.close()


def query_json(session: zenoh.Session, key: str, timeout: float = 2.0) -> dict[str, Any] | None:
    for reply in session.get(key, timeout=timeout):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
    return None


def recorded_gripper_stamps(path: Path) -> set[int]:
    """The stamps of every gripper state a recording holds: a replay's decision may name any
    of them (its pacing can deliver one more or fewer before the decision)."""
    return {
        schemas.decode(m.payload, schemas.GripperState).stamp_ns
        for m in read_recording(path)
        if m.key.endswith("/gripper/state")
    }


def alive_tokens(session: zenoh.Session, expr: str, timeout: float = 2.0) -> set[str]:
    return {
        str(reply.ok.key_expr)
        for reply in session.liveliness().get(expr, timeout=timeout)
        if reply.ok is not None
    }


def start_loadgen(
    spawn: Callable[..., Proc],
    router: str,
    *,
    robot: str = "gen3",
    duration: float = 10.0,
    joint_rate: float = 1000.0,
    camera_rate: float = 30.0,
    extra: tuple[str, ...] = (),
) -> Proc:
    """``handover loadgen`` publishing one robot's joint states and camera frames."""
    return spawn(
        "loadgen",
        "--robot",
        robot,
        "--connect",
        router,
        "--duration",
        str(duration),
        "--joint-rate",
        str(joint_rate),
        "--camera-rate",
        str(camera_rate),
        *extra,
    )


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory):
    """3 subjects × 6 actions × 4 trials through collect --batch and dataset torque (the
    torque classifier's training and service tests share it)."""
    root = tmp_path_factory.mktemp("torque")
    subprocess.run(
        [
            sys.executable,
            "-m",
            "tools.cli",
            "collect",
            "--batch",
            "--subjects",
            "d01,d02,d03",
            "--trials",
            "4",
            "--workers",
            "2",
            "-o",
            str(root / "trials"),
        ],
        cwd=ROOT,
        check=True,
        capture_output=True,
        timeout=300,
    )
    subprocess.run(
        [
            sys.executable,
            "-m",
            "tools.cli",
            "dataset",
            "torque",
            "--from",
            str(root / "trials"),
            "-o",
            str(root / "windows.npz"),
        ],
        cwd=ROOT,
        check=True,
        capture_output=True,
        timeout=300,
    )
    return root
