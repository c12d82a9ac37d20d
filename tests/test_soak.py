"""The soak, shortened: 10 simulated robots' continuous trials for a minute, recording on.

The full one (30 minutes) is ``bench/bench_soak.py``; the same code runs both.
"""

import pytest

from bench.bench_soak import run_soak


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
