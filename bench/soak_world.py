"""The soak in the simulated world: the real detector on rendered frames, recording on.

``bench/bench_soak.py --detector real``. The whole pipeline of ``handover experiment``
(router, world, robot_bridge, gripper, torque_classifier, fingertip_detector, fusion) and a
recorder of ``handover/**`` (a new file every 5 minutes) run for the soak's length, and the
adversarial scenarios (``sim/scenarios.py``) are played in the world one after another,
each drawn fresh (the catalogue in turn, each by the population's next subject, as
``handover scenarios`` draws them), so the detector's verdicts on the world's frames, not a
played "grasped", pair with the classifier's estimates. Each process's resident memory and
the recorder's counts are sampled every ``sample_s``; at the end the recording is read back
in full (CRCs, footers); the samples are written to ``soak_series.json``.

One robot: the world renders and simulates every frame and the detector runs its network on
each, about 1.4 of the machine's two cores for one robot (40 s of a three-scenario run took
56 s of CPU), so one is what this machine carries. The scenarios come from the development
population: a figure for development, not a sealed result (bench/bench_scenarios.py runs
the sealed rounds).
"""

import json
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from bench._harness import free_port, memory_growth
from bench.fleet import rss_mb
from common import keys
from common.mcap_io import read_recording
from common.session import ZenohSettings, open_session
from tools import scenarios as suite
from tools.launcher import Child
from tools.scenario_report import summarise, write
from tools.scenario_world import WorldHooks, run_in_world

POPULATION = "dev"


def _recorder_status(session: zenoh.Session) -> dict[str, Any]:
    for reply in session.get(keys.RECORDER_STATUS, timeout=3.0):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
    return {}


class Sampler:
    """The children's resident memory and the recorder's counts, every ``every_s``."""

    def __init__(self, endpoint: str, every_s: float) -> None:
        self.endpoint = endpoint
        self.every_s = every_s
        self.memory: dict[str, list[tuple[float, float]]] = {}
        self.recorder: list[dict[str, Any]] = []
        self.restarts: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._children: list[Child] = []
        self.began = time.monotonic()

    def start(self, children: list[Child]) -> None:
        self._children = children
        self.began = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="soak-sampler", daemon=True)
        self._thread.start()

    def finish(self) -> None:
        """The last sample, taken while the pipeline is still up; then stop."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        with open_session(ZenohSettings(connect=[self.endpoint])) as session:
            self._sample(session)
        self.restarts = {child.name: child.restarts for child in self._children}

    def _run(self) -> None:
        with open_session(ZenohSettings(connect=[self.endpoint])) as session:
            while not self._stop.wait(self.every_s):
                self._sample(session)

    def _sample(self, session: zenoh.Session) -> None:
        t = time.monotonic() - self.began
        for child in self._children:
            process = child.process
            value = rss_mb(process.pid) if process is not None else None
            if value is not None:
                self.memory.setdefault(child.name, []).append((t, value))
        self.recorder.append({"t": round(t, 1), **_recorder_status(session)})


def run_world_soak(
    duration_s: float, warmup_s: float, out: Path, sample_s: float = 10.0
) -> dict[str, Any]:
    """The soak's figures; the scenario report (REPORT.md, runs.csv) is written to ``out``,
    the recording to ``out/recording``."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    recording = out / "recording"
    recording.mkdir(parents=True, exist_ok=True)
    sampler = Sampler(endpoint, sample_s)
    # More scenarios than the soak can play: it stops starting them when its time is up.
    planned = suite.plan(max(26, round(duration_s)), POPULATION)
    hooks = WorldHooks(
        record_dir=str(recording),
        until=None,
        started=lambda children: _begin(hooks, sampler, children, duration_s),
        finished=sampler.finish,
    )
    runs = run_in_world(planned, "fusion", [], endpoint, hooks)
    meta = {
        "late_samples": None,
        "population": POPULATION,
        "subjects": f"{suite.POPULATIONS[POPULATION][0]}–{suite.POPULATIONS[POPULATION][-1]}",
        "policy": "fusion",
        "robots": 1,
        "fusion_args": [],
        "wrist_sensor": False,
        "detector": "real",
        "commit": suite.commit(),
    }
    summary = summarise(runs, meta)
    write(runs, summary, out)
    parts = sorted(recording.glob("*.mcap"))
    read_back = sum(1 for part in parts for _ in read_recording(part))  # CRCs, footers
    last = sampler.recorder[-1] if sampler.recorder else {}
    series = {
        "memory_mb": {
            name: [[round(t, 1), round(v, 1)] for t, v in samples]
            for name, samples in sampler.memory.items()
        },
        "recorder": [
            {k: row.get(k) for k in ("t", "recorded_total", "pending", "dropped")}
            for row in sampler.recorder
        ],
    }
    (out / "soak_series.json").write_text(json.dumps(series) + "\n")
    pending = [row.get("pending") or 0 for row in sampler.recorder]
    return {
        "detector": "real",
        "robots": 1,
        "duration_s": round(duration_s),
        "runs": summary["runs"],
        "false_releases": summary["false_releases"],
        "keep_runs": summary["keep_runs"],
        "receiving_runs": summary["receiving_runs"],
        "receiving_released": summary["receiving_released"],
        "missed": summary["receiving_runs"] - summary["receiving_released"]["count"],
        "object_lost": summary["object_lost"],
        "memory": memory_growth(sampler.memory, warmup_s),
        "restarts": {name: n for name, n in sampler.restarts.items() if n},
        "recorder_dropped": last.get("dropped"),
        "recorded": last.get("recorded_total"),
        "mcap_files": len(parts),
        "mcap_messages": read_back,
        "mcap_bytes": sum(part.stat().st_size for part in parts),
        "recorder_samples": len(sampler.recorder),
        "recorder_pending_max": max(pending, default=None),  # samples queued for the disk
        "recorder_pending_last": pending[-1] if pending else None,
    }


def _begin(hooks: WorldHooks, sampler: Sampler, children: list[Child], duration_s: float) -> None:
    """The pipeline is up: the soak's clock starts now, not at the processes' start-up."""
    hooks.until = time.monotonic() + duration_s
    sampler.start(children)
