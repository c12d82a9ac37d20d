"""The soak, shortened: 10 simulated robots' continuous trials for a minute, recording on.

The full one (30 minutes) is ``bench/bench_soak.py``; the same code runs both.
"""

import pytest

from bench.bench_soak import run_soak
from sim.scenarios import NAMES


@pytest.mark.timeout(600)
def test_ten_robots_for_a_minute_miss_nothing_drop_nothing_and_record_a_valid_file(
    tmp_path,
) -> None:
    report = run_soak(
        robots=10, duration_s=60, warmup_s=20, out=tmp_path, acts=12, split_minutes=0.4, workers=1
    )
    assert report["trials"] >= 100, report  # ~4.8 s a trial, per robot (1.5 s still first)
    assert report["fleet_late_ticks"] == 0, report  # the fleet kept its own schedule
    assert report["missed"] == 0 and report["false_releases"] == 0, report
    assert report["recorder_dropped"] == 0, report
    # The files are complete (footer, CRCs) and hold every sample the recorder counted.
    assert report["mcap_files"] >= 2, report
    assert report["mcap_messages"] == report["recorded"] > 30_000, report
    for name, figures in report["memory"].items():
        assert figures["growth_pct"] < 10, (name, report["memory"])


def test_the_host_meter_reads_stolen_cpu_time_how_late_a_bare_process_wakes_and_its_speed() -> None:
    """bench_scale's step reports what the machine did to latency beside the pipeline's."""
    import time

    from bench._harness import HostMeter, cpu_times, speed_reference_us

    stolen, total = cpu_times()
    assert 0 <= stolen <= total
    speed_us = speed_reference_us(rounds=2, iterations=2000)
    assert 0.0 < speed_us < 1000.0
    with HostMeter(2.0, speed_us=speed_us) as host:
        time.sleep(2.0)
    figures = host.summary()
    assert figures["speed_us"] == speed_us
    assert 0.0 <= figures["steal"] <= 1.0 and 0.0 <= figures["steal_max_1s"] <= 1.0
    assert len(host.shares) >= 1
    p99, worst = figures["wake_late_ms_p99"], figures["wake_late_ms_max"]
    assert p99 is not None and worst is not None and 0.0 <= p99 <= worst


@pytest.mark.timeout(400)
def test_the_soak_in_the_world_plays_fresh_scenarios_to_the_real_detector_and_records(
    tmp_path,
) -> None:
    """bench_soak --detector real, shortened: the whole pipeline and the real detector on
    the world's frames, scenarios drawn fresh one after another, memory sampled, and the
    recording read back whole."""
    from bench.soak_world import run_world_soak

    report = run_world_soak(duration_s=30, warmup_s=6, out=tmp_path, sample_s=3.0)
    assert report["runs"] >= 2, report
    names = [row.split(",")[0] for row in (tmp_path / "runs.csv").read_text().splitlines()[1:]]
    assert names == list(NAMES[: len(names)]), names  # the catalogue in turn, none repeated
    assert report["false_releases"] == 0, report
    assert report["recorder_dropped"] == 0 and report["restarts"] == {}, report
    assert report["mcap_files"] >= 1 and report["mcap_messages"] >= report["recorded"] > 1000
    assert {"world", "fingertip_detector", "fusion", "recorder"} <= set(report["memory"])
    assert (tmp_path / "REPORT.md").read_text().startswith("# Adversarial scenarios")
