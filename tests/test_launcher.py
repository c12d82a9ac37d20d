"""``handover up``'s supervisor with real child processes: the order it stops them in."""

import sys
import threading
import time
from pathlib import Path

from tools.launcher import Child, Supervisor

# Notes when SIGTERM came and when it was done, taking ``delay`` seconds to stop.
CHILD = """
import signal, sys, time
path, delay = sys.argv[1], float(sys.argv[2])
def on_term(signum, frame):
    with open(path, "a") as out:
        out.write(f"term {time.time()}\\n")
    time.sleep(delay)
    with open(path, "a") as out:
        out.write(f"done {time.time()}\\n")
    sys.exit(0)
signal.signal(signal.SIGTERM, on_term)
open(path, "a").write("up\\n")
while True:
    time.sleep(0.05)
"""


def _times(path: Path) -> dict[str, float]:
    return {
        k: float(v) for k, v in (line.split() for line in path.read_text().split("\n")[1:] if line)
    }


def test_the_router_is_stopped_only_after_every_service_has_stopped(tmp_path: Path) -> None:
    logs = {name: tmp_path / f"{name}.log" for name in ("router", "fusion", "recorder")}
    delays = {"router": 0.0, "fusion": 0.6, "recorder": 0.3}
    children = [
        Child(name, [sys.executable, "-c", CHILD, str(logs[name]), str(delays[name])])
        for name in ("router", "fusion", "recorder")
    ]
    supervisor = Supervisor(children, threading.Event())
    for child in children:
        child.start()
    deadline = time.monotonic() + 10
    while not all(p.exists() and p.read_text().startswith("up") for p in logs.values()):
        assert time.monotonic() < deadline
        time.sleep(0.05)
    supervisor.stop_all()
    times = {name: _times(path) for name, path in logs.items()}
    assert all(child.process is not None and child.process.returncode == 0 for child in children)
    last_service_done = max(times["fusion"]["done"], times["recorder"]["done"])
    assert times["router"]["term"] >= last_service_done, times
    # The services were stopped together, not one after another.
    assert abs(times["fusion"]["term"] - times["recorder"]["term"]) < 0.2, times
