"""Shared by the benchmarks: real routers and handover processes on loopback."""

import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from tools.launcher import free_port as free_port  # re-exported: the benchmarks import it here

ROOT = Path(__file__).resolve().parent.parent


def handover(
    *args: str, log: Path | None = None, tree: Path | None = None
) -> subprocess.Popen[bytes]:
    """A ``handover`` process; ``tree``: another checkout to run it from (a baseline)."""
    out = open(log, "wb") if log else subprocess.DEVNULL  # noqa: SIM115
    env = None
    if tree is not None:
        env = {**os.environ, "PYTHONPATH": str(tree)}
    return subprocess.Popen(
        [sys.executable, "-m", "tools.cli", *args],
        cwd=tree or ROOT,
        stdout=out,
        stderr=subprocess.STDOUT,
        env=env,
    )


@contextmanager
def router() -> Iterator[str]:
    port = free_port()
    proc = handover("router", "--listen", f"tcp/127.0.0.1:{port}")
    deadline = time.monotonic() + 15
    while True:
        with socket.socket() as sock:
            if sock.connect_ex(("127.0.0.1", port)) == 0:
                break
        if time.monotonic() > deadline or proc.poll() is not None:
            raise RuntimeError("router did not come up")
        time.sleep(0.05)
    try:
        yield f"tcp/127.0.0.1:{port}"
    finally:
        proc.terminate()
        proc.wait(10)


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q / 100 * (len(ordered) - 1)))]


def result(**figures: float | int | str) -> None:
    """The one line every benchmark ends with."""
    print("RESULT " + " ".join(f"{k}={v}" for k, v in figures.items()), flush=True)


def sealed_commit(kind: str) -> tuple[str, Path]:
    """The commit a sealed run reports, and its report's folder (both refused if unfit)."""
    dirty = subprocess.run(
        ["git", "status", "--porcelain"], cwd=ROOT, capture_output=True, text=True
    ).stdout
    if dirty.strip():
        raise SystemExit(
            "the sealed evaluation runs on a committed tree only (git status is not clean)"
        )
    commit = subprocess.run(
        ["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()
    out = ROOT / "docs/study" / f"{kind}-sealed-{commit[:7]}"
    if out.exists():
        raise SystemExit(f"{out} exists: the sealed population has been run at this commit")
    return commit, out
