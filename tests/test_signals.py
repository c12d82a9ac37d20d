"""SIGTERM stops every long-running process, whichever of its threads the kernel hands it to.

A signal sent to a process goes to any one of its threads that does not block it. Every
process here runs Zenoh's threads beside the main one. When one of them takes the SIGTERM,
CPython runs the Python handler only once the main thread next comes back to the interpreter.
A main thread parked in a wait without a timeout then never stops. This happened under
``handover up`` after restarts: the router and the recorder each ignored SIGTERM for the whole
grace period. Here the signal is sent straight to a Zenoh thread (``tgkill``), so each run
reproduces that case.
"""

import ctypes
import os
import signal
import time
from pathlib import Path

import pytest

from common import keys
from tests.conftest import Proc, alive_tokens, free_port, wait_for, wait_listening

_libc = ctypes.CDLL(None, use_errno=True)
# Zenoh's runtime names its threads after their pools: app-0, net-0, acc-0, rx-0, tx-0 …
ZENOH_THREAD_PREFIXES = ("app-", "net-", "acc-", "rx-", "tx-")


def zenoh_threads(pid: int) -> list[int]:
    threads = []
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            name = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
        except FileNotFoundError:  # the thread ended while we looked
            continue
        if int(tid) != pid and name.startswith(ZENOH_THREAD_PREFIXES):
            threads.append(int(tid))
    return sorted(threads)


def signal_thread(pid: int, tid: int, signum: int) -> None:
    if _libc.tgkill(pid, tid, signum) != 0:
        raise OSError(ctypes.get_errno(), f"tgkill({pid}, {tid}, {signum})")


# command line after `handover`, and the liveliness key that says it is up (None: no token)
PROCESSES = {
    "fusion": (["fusion"], "handover/gen3/alive/fusion"),
    "gripper": (["gripper"], "handover/gen3/alive/gripper"),
    "torque_classifier": (["torque_classifier"], "handover/gen3/alive/torque_classifier"),
    "fingertip_detector": (["fingertip_detector"], "handover/gen3/alive/fingertip_detector"),
    "robot_bridge": (["robot_bridge"], "handover/gen3/alive/robot_bridge"),
    "world": (["world"], "handover/gen3/alive/world"),
    "recorder": (["record", "--dir", "{tmp}"], keys.RECORDER_ALIVE),
    "echo": (["echo", "handover/**"], None),
    "foxglove": (["foxglove", "--port", "{port}"], None),
}


@pytest.mark.parametrize("name", PROCESSES)
def test_a_sigterm_taken_by_a_zenoh_thread_still_stops_the_process(
    name: str, router, client, spawn, tmp_path: Path
) -> None:
    command, alive_key = PROCESSES[name]
    args = [a.format(tmp=tmp_path, port=free_port()) for a in command]
    proc: Proc = spawn(*args, "--connect", router)
    if alive_key is not None:
        wait_for(lambda: proc.alive() and alive_tokens(client, alive_key), 60)
    threads = wait_for(lambda: proc.alive() and zenoh_threads(proc.popen.pid), 60)
    time.sleep(0.5)  # past its start-up: the main thread is in its wait for a stop
    assert proc.alive(), proc.output()
    signal_thread(proc.popen.pid, threads[0], signal.SIGTERM)
    started = time.monotonic()
    assert proc.popen.wait(10) == 0, proc.output()
    assert time.monotonic() - started < 2.0, proc.output()


def test_the_router_stops_on_a_sigterm_taken_by_a_zenoh_thread(spawn) -> None:
    port = free_port()
    router = spawn("router", "--listen", f"tcp/127.0.0.1:{port}")
    wait_listening(router, port)
    wait_for(lambda: " up (" in router.output(), 10)  # listening comes before that
    threads = zenoh_threads(router.popen.pid)
    time.sleep(0.5)
    signal_thread(router.popen.pid, threads[0], signal.SIGTERM)
    started = time.monotonic()
    assert router.popen.wait(10) == 0, router.output()
    assert time.monotonic() - started < 2.0
    assert "router stopped" in router.output()
