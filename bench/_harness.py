"""Shared by the benchmarks: real routers and handover processes on loopback."""

import json
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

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


def cpu_times() -> tuple[int, int]:
    """The machine's CPU time so far, (stolen, all), in clock ticks (from /proc/stat).

    Stolen time is time the hypervisor gave this virtual machine's CPUs to others: the
    processes were ready to run and did not (``man 5 proc``, the "steal" column).
    """
    fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
    return fields[7], sum(fields)


def speed_reference_us(rounds: int = 5, iterations: int = 20_000) -> float:
    """How fast this machine runs fixed work now: µs an iteration, the best of ``rounds``.

    The virtual machines these figures come from differ from boot to boot: the same
    services' per-sample logic (``bench_per_sample`` at 2df814e) took 44.7–46.7 µs a joint
    state on 2026-12-18's boot and 20.5–20.6 µs on 2026-12-24's, with nothing stolen on
    either. A latency measured on one boot says little about another without a figure of
    the machine's own speed beside it. The work is the pipeline's kind (numpy on seven
    values, a comprehension over them, a dict's lookups) and must never change, or figures
    taken before and after the change no longer compare.
    """
    import numpy as np

    base = np.linspace(-1.0, 1.0, 7)
    scale = np.full(7, 0.5)
    table = {f"r{k:03d}": k for k in range(100)}
    best = float("inf")
    for _ in range(rounds):
        started = time.perf_counter()
        total = 0.0
        value = base
        for k in range(iterations):
            value = np.abs((value - base) * scale) + base
            total += float(value.max())
            total += sum([v * 0.5 for v in value.tolist()])
            total += table[f"r{k % 100:03d}"]
        best = min(best, (time.perf_counter() - started) / iterations * 1e6)
    return round(best, 3)


class HostMeter:
    """What the machine itself did to latency while it runs: stolen CPU time and wake-ups.

    On a shared virtual machine the tail of a latency can be the host's rather than the
    code's: a second in which 40 % of the CPU time was stolen stretches every pause in it.
    Two figures tell them apart: the share of CPU time stolen (overall and in the worst
    second), and how late a process that does nothing else wakes from a 1 ms sleep (p99 and
    max; a separate process, so that no GIL of ours is in it): the floor that any service
    on this machine, at that moment, stands on.
    """

    def __init__(
        self, seconds: float, period_s: float = 1.0, speed_us: float | None = None
    ) -> None:
        self.seconds = seconds
        self.speed_us = speed_us  # speed_reference_us() just before, where the caller took it
        self.period_s = period_s
        self.shares: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="host-meter", daemon=True)
        self._wake: dict[str, float] = {}

    def __enter__(self) -> "HostMeter":
        self._first = cpu_times()
        self._thread.start()
        self._probe = subprocess.Popen(
            [sys.executable, "-c", f"from bench._harness import wake_lateness; "
             f"wake_lateness({self.seconds!r})"],
            cwd=ROOT, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join()
        self._last = cpu_times()
        try:
            out, _ = self._probe.communicate(timeout=self.seconds + 30)
            self._wake = json.loads(out)
        except (subprocess.TimeoutExpired, ValueError):
            self._probe.kill()
            self._probe.wait()

    def _run(self) -> None:
        before = cpu_times()
        while not self._stop.wait(self.period_s):
            now = cpu_times()
            if now[1] > before[1]:
                self.shares.append((now[0] - before[0]) / (now[1] - before[1]))
            before = now

    def summary(self) -> dict[str, float | None]:
        all_ticks = self._last[1] - self._first[1]
        stolen = (self._last[0] - self._first[0]) / all_ticks if all_ticks else 0.0
        return {
            "steal": round(stolen, 3),
            "steal_max_1s": round(max(self.shares, default=0.0), 3),
            "wake_late_ms_p99": self._wake.get("p99"),
            "wake_late_ms_max": self._wake.get("max"),
            "speed_us": self.speed_us,
        }


def wake_lateness(seconds: float) -> None:
    """Sleep 1 ms over and over for ``seconds``; print how late each wake-up came (JSON)."""
    late: list[float] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        before = time.perf_counter()
        time.sleep(0.001)
        late.append((time.perf_counter() - before - 0.001) * 1e3)
    print(json.dumps({"p99": round(percentile(late, 99), 2), "max": round(max(late), 2)}))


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


def memory_growth(memory: dict[str, list[tuple[float, float]]], warmup_s: float) -> dict[str, Any]:
    """Each process's resident memory from the end of the warm-up to the end."""
    out = {}
    for name, samples in memory.items():
        after = [value for t, value in samples if t >= warmup_s]
        if len(after) >= 2:
            out[name] = {
                "at_warmup_mb": round(after[0], 1),
                "end_mb": round(after[-1], 1),
                "max_mb": round(max(after), 1),
                "growth_pct": round((after[-1] - after[0]) / after[0] * 100, 2),
            }
    return out
