"""The `handover` entry point, `handover up` supervision and `handover status`."""

import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from common import keys
from common.session import ZenohSettings, open_session
from tests.conftest import ROOT, alive_tokens, free_port, query_json, start_loadgen, wait_for


def _handover(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tools.cli", *args],
        cwd=ROOT,
        text=True,
        capture_output=True,
        timeout=timeout,
    )


def test_help_lists_tools_and_services() -> None:
    result = _handover("--help")
    assert result.returncode == 0
    for name in ("router", "record", "replay", "up", "status", "robot_bridge", "fusion"):
        assert name in result.stdout


def test_unknown_command_and_bad_arguments_fail_clearly() -> None:
    assert "unknown command" in _handover("frobnicate").stderr
    result = _handover("fusion", "--robot", "gen3", "--policy", "magic")
    assert result.returncode == 2 and "invalid choice: 'magic'" in result.stderr
    result = _handover("experiment", "--subjects", "31")
    assert result.returncode == 2 and "s01 … s30" in result.stderr


def test_services_run_as_python_modules() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "tools.cli", "record", "--help"],
        cwd=ROOT,
        text=True,
        capture_output=True,
        timeout=30,
    )
    assert result.returncode == 0 and "--duration" in result.stdout


def test_up_supervises_and_status_reports(tmp_path, spawn) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    up = spawn("up", "--listen", endpoint, "--record", str(tmp_path / "rec"))
    session = open_session(ZenohSettings(connect=[endpoint], connect_timeout_s=20))
    try:
        wait_for(lambda: alive_tokens(session, keys.RECORDER_ALIVE), 20)
        table = _handover("status", "--connect", endpoint)
        assert table.returncode == 0, table.stderr
        assert "recorder" in table.stdout and "True" in table.stdout
        first_pid = query_json(session, keys.RECORDER_STATUS)["pid"]
        os.kill(first_pid, signal.SIGKILL)  # the supervisor must bring it back

        def restarted() -> bool:
            status = query_json(session, keys.RECORDER_STATUS, timeout=0.5)
            return bool(status) and status["pid"] != first_pid

        wait_for(restarted, 20)
        assert "restarting" in up.output()
    finally:
        session.close()
    started = time.monotonic()
    assert up.terminate(timeout=15) == 0
    assert time.monotonic() - started < 7
    assert "all stopped" in up.output()


def test_json_line_logs(router, spawn) -> None:
    proc = start_loadgen(
        spawn, router, duration=0.5, joint_rate=10, camera_rate=0, extra=("--log-format", "json")
    )
    assert proc.popen.wait(30) == 0
    lines = [json.loads(line) for line in proc.output().splitlines() if line.strip()]
    assert {"ts", "level", "logger", "msg"} <= lines[0].keys()
    assert any("sent" in line["msg"] for line in lines)


def test_health_answers_for_healthchecks(router, spawn) -> None:
    assert _handover("health", "router", "--connect", router).returncode == 0
    missing = _handover("health", "gripper", "--connect", router, "--timeout", "1")
    assert missing.returncode == 1 and "did not answer" in missing.stderr
    start_loadgen(spawn, router, joint_rate=40.0, camera_rate=1.0, duration=30.0)
    wait_for(lambda: _handover("health", "loadgen", "--connect", router).returncode == 0, 20)
    wrong = _handover("health", "loadgen", "--connect", router, "--require", "service=other")
    assert wrong.returncode == 1 and "not 'other'" in wrong.stderr
    closed = _handover(
        "health", "router", "--connect", f"tcp/127.0.0.1:{free_port()}", "--timeout", "1"
    )
    assert closed.returncode == 1


def test_health_of_a_listener_is_a_port_that_accepts_and_the_files_it_names(tmp_path) -> None:
    calibration = tmp_path / "gen3.json"
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        endpoint = f"127.0.0.1:{server.getsockname()[1]}"
        waiting = _handover("health", "listener", "--tcp", endpoint, "--file", str(calibration))
        assert waiting.returncode == 1 and "no such file" in waiting.stderr
        calibration.write_text("{}")
        ready = _handover("health", "listener", "--tcp", endpoint, "--file", str(calibration))
        assert ready.returncode == 0, ready.stderr
    refused = _handover("health", "listener", "--tcp", endpoint, "--timeout", "1")
    assert refused.returncode == 1 and endpoint in refused.stderr
    assert _handover("health", "listener").returncode == 2  # nothing to check is a usage error


def test_health_of_a_listening_port_connects_to_nothing() -> None:
    """--port reads the kernel's table: a server that takes one client at a time (as the
    SDH's emulator does) never finds a probe's connection queued behind its client."""
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(1)
        port = str(server.getsockname()[1])
        server.settimeout(0.5)
        for _ in range(3):
            assert _handover("health", "listener", "--port", port).returncode == 0
        with pytest.raises(TimeoutError):
            server.accept()  # no probe ever connected
    closed = _handover("health", "listener", "--port", port)
    assert closed.returncode == 1 and f"port {port}: nothing listens" in closed.stderr
