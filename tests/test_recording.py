"""The recorder against real traffic: completeness, byte identity, crash safety."""

import hashlib
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from mcap.reader import make_reader

from common import keys, schemas
from common.mcap_io import read_recording, recording_summary, salvage_recording
from tests.conftest import alive_tokens, query_json, start_loadgen, wait_for

ROOT = Path(__file__).resolve().parent.parent


def _start_recorder(spawn, client, router, path: Path, *extra: str):
    proc = spawn("record", "--connect", router, "-o", str(path), *extra)
    wait_for(lambda: alive_tokens(client, keys.RECORDER_ALIVE), 15)
    wait_for(lambda: (query_json(client, keys.RECORDER_STATUS) or {}).get("recording"), 10)
    return proc


def _manifest(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_ten_seconds_of_camera_and_1khz_joints_recorded_completely(
    router, client, spawn, tmp_path
) -> None:
    out = tmp_path / "session.mcap"
    recorder = _start_recorder(spawn, client, router, out)
    manifest_path = tmp_path / "sent.jsonl"
    gen = start_loadgen(
        spawn,
        router,
        duration=10,
        joint_rate=1000,
        camera_rate=30,
        extra=("--manifest", str(manifest_path)),
    )
    assert gen.popen.wait(60) == 0, gen.output()
    sent = _manifest(manifest_path)
    wait_for(lambda: query_json(client, keys.RECORDER_STATUS)["received"] >= len(sent), 30)
    status = query_json(client, keys.RECORDER_STATUS)
    assert status["rejected"] == 0 and status["dropped"] == 0
    assert recorder.terminate(timeout=30) == 0, recorder.output()

    by_topic: dict[str, int] = {}
    for entry in sent:
        by_topic[entry["key"]] = by_topic.get(entry["key"], 0) + 1
    assert by_topic["handover/gen3/joint_states"] >= 9_500
    assert 290 <= by_topic["handover/gen3/camera/color"] <= 310

    recorded = list(read_recording(out, validate_crcs=True))
    assert len(recorded) == len(sent)
    received = {(m.key, m.sequence): m for m in recorded}
    for entry in sent:
        message = received[(entry["key"], entry["seq"])]
        assert hashlib.sha256(message.payload).hexdigest() == entry["sha256"]
        header = schemas.decode_header(message.payload)
        assert message.publish_time_ns == header.stamp_ns
        assert message.schema == header.schema
        assert message.zenoh_encoding == f"application/msgpack;{header.schema}"
    log_times = [m.log_time_ns for m in recorded]
    assert log_times == sorted(log_times)

    salvaged = salvage_recording(out)  # front to back: the data-section CRC too
    assert salvaged.complete and len(salvaged.messages) == len(sent)
    with open(out, "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert {c.message_encoding for c in summary.channels.values()} == {"msgpack"}
    assert {c.schema_id for c in summary.channels.values()} == {0}
    assert {i.compression for i in summary.chunk_indexes} == {"zstd"}
    assert recording_summary(out)["topics"] == by_topic


def test_sigterm_while_recording_leaves_a_complete_file(router, client, spawn, tmp_path) -> None:
    out = tmp_path / "term.mcap"
    recorder = _start_recorder(spawn, client, router, out)
    gen = start_loadgen(spawn, router, duration=30, joint_rate=1000, camera_rate=30)
    wait_for(lambda: query_json(client, keys.RECORDER_STATUS)["recorded"] > 2000, 20)
    assert recorder.terminate(timeout=10) == 0
    gen.terminate()
    summary = recording_summary(out)
    assert summary["messages"] > 2000
    assert len(list(read_recording(out, validate_crcs=True))) == summary["messages"]


def test_sigkill_leaves_a_file_readable_up_to_the_last_chunk(
    router, client, spawn, tmp_path
) -> None:
    out = tmp_path / "killed.mcap"
    recorder = _start_recorder(spawn, client, router, out)
    gen = start_loadgen(spawn, router, duration=30, joint_rate=1000, camera_rate=30)
    wait_for(lambda: query_json(client, keys.RECORDER_STATUS)["recorded"] > 3000, 20)
    time.sleep(1.5)  # at least one time-based chunk flush since
    recorded_before_kill = query_json(client, keys.RECORDER_STATUS)["recorded"]
    recorder.popen.send_signal(signal.SIGKILL)
    recorder.popen.wait(10)
    gen.terminate()
    salvaged = salvage_recording(out)
    assert not salvaged.complete
    assert len(salvaged.messages) >= recorded_before_kill - 2000  # ≤ 1 s of traffic lost
    joints = [m for m in salvaged.messages if m.key == "handover/gen3/joint_states"]
    seqs = [m.sequence for m in joints]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # a gap-free prefix
    for message in salvaged.messages[-50:]:
        schemas.decode(message.payload)


def test_start_stop_and_status_queryables(router, client, spawn, tmp_path) -> None:
    spawn("record", "--connect", router, "--dir", str(tmp_path), "--idle")
    wait_for(lambda: alive_tokens(client, keys.RECORDER_ALIVE), 15)
    assert query_json(client, keys.RECORDER_STATUS)["recording"] is False
    assert query_json(client, f"{keys.RECORDER_START}?file=../escape.mcap")["ok"] is False
    started = query_json(client, f"{keys.RECORDER_START}?file=one.mcap")
    assert started == {"ok": True, "file": str(tmp_path / "one.mcap")}
    assert query_json(client, f"{keys.RECORDER_START}?file=two.mcap")["ok"] is False
    gen = start_loadgen(spawn, router, duration=1, joint_rate=100, camera_rate=0)
    assert gen.popen.wait(30) == 0
    wait_for(lambda: query_json(client, keys.RECORDER_STATUS)["recorded"] >= 95, 10)
    stopped = query_json(client, keys.RECORDER_STOP, timeout=10)
    assert stopped["ok"] and stopped["messages"] >= 95
    assert recording_summary(tmp_path / "one.mcap")["messages"] == stopped["messages"]
    assert query_json(client, keys.RECORDER_STOP)["ok"] is False


def test_a_split_recording_is_complete_files_that_together_hold_every_sample(
    router, client, spawn, tmp_path
) -> None:
    out = tmp_path / "long.mcap"
    recorder = _start_recorder(spawn, client, router, out, "--split-minutes", "0.05")  # 3 s
    manifest_path = tmp_path / "sent.jsonl"
    gen = start_loadgen(
        spawn, router, duration=8, joint_rate=200, camera_rate=10,
        extra=("--manifest", str(manifest_path)),
    )  # fmt: skip
    assert gen.popen.wait(60) == 0, gen.output()
    sent = {(e["key"], e["seq"]) for e in _manifest(manifest_path)}
    time.sleep(2.0)
    status = query_json(client, keys.RECORDER_STATUS)
    # Every sample sent is recorded, the ones that arrived during a split included (until
    # 2026-12-17 those were let go, uncounted, and a 1 % tolerance here hid it).
    assert status["recorded_total"] == status["received"] == len(sent), status
    assert status["dropped"] == 0, status
    assert recorder.terminate(timeout=30) == 0, recorder.output()
    parts = [out, *sorted(tmp_path.glob("long-*.mcap"))]
    assert len(parts) >= 3, parts
    recorded = [(m.key, m.sequence) for p in parts for m in read_recording(p, validate_crcs=True)]
    assert len(recorded) == len(set(recorded)) == status["received"]  # no sample twice
    assert set(recorded) == sent


_HELD_PAYLOADS = """
import sys
from tools.recorder import keep_large_buffers_mapped
def rss_mb():
    status = open("/proc/self/status").read().splitlines()
    return next(int(l.split()[1]) / 1024 for l in status if l.startswith("VmRSS:"))
if sys.argv[1] == "fixed":
    assert keep_large_buffers_mapped()
primer = bytearray(4 << 20)  # one block over the threshold, mapped and freed: glibc raises it
del primer
before = rss_mb()
held, kept = [], []
for _ in range(200):  # depth frames held until written, and colour frames kept between them
    held.append(b"\x01" * 614400)
    kept.append(b"\x01" * 100_000)  # under the threshold: the heap's, in either case
del held
print(rss_mb() - before - 200 * 100_000 / 2**20)
"""


def test_payloads_the_recorder_held_are_given_back_once_freed() -> None:
    def retained_mb(mode: str) -> float:
        run = subprocess.run(
            [sys.executable, "-c", _HELD_PAYLOADS, mode],
            cwd=ROOT, capture_output=True, text=True, check=True, timeout=60,
        )  # fmt: skip
        return float(run.stdout)

    # 117 MB of depth frames freed. glibc's own threshold, raised by the first large free:
    # the frames came from the heap, between payloads still held, which keeps what was freed.
    assert retained_mb("default") > 50
    # Fixed at 128 KiB: every frame had its own mapping, returned on free.
    assert retained_mb("fixed") < 5
