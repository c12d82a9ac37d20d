"""Replay: same payloads, same order, recorded timing, optional re-keying."""

import itertools
import random
import threading
import time

import zenoh

from common import schemas
from common.mcap_io import RecordingWriter
from tests.conftest import wait_for
from tests.examples import J7


def _write_session(path, count: int = 300, seed: int = 4) -> list[tuple[str, bytes, int]]:
    """Joint states and camera info at irregular intervals (2 to 30 ms)."""
    rng = random.Random(seed)
    writer = RecordingWriter(path)
    written = []
    log_ns = 1_700_000_000_000_000_000
    for seq in range(count):
        log_ns += rng.randint(2, 30) * 1_000_000
        if seq % 10 == 0:
            key = "handover/gen3/camera/info"
            message = schemas.CameraInfo(
                stamp_ns=log_ns - 500,
                seq=seq // 10,
                robot="gen3",
                width=424,
                height=240,
                fx=300.0,
                fy=300.0,
                cx=212.0,
                cy=120.0,
                depth_scale=0.001,
                frame="cam",
            )
        else:
            key = "handover/gen3/joint_states"
            message = schemas.JointState(
                stamp_ns=log_ns - 1000,
                seq=seq,
                robot="gen3",
                name=J7,
                position=[rng.random() for _ in range(7)],
                velocity=[0.0] * 7,
                effort=[1.0] * 7,
            )
        payload = schemas.encode(message)
        writer.write(key, payload, log_ns)
        written.append((key, payload, log_ns))
    writer.close()
    return written


def _collect(client: zenoh.Session, expr: str):
    got: list[tuple[str, bytes, float, str]] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        arrived = time.monotonic()
        with lock:
            got.append(
                (str(sample.key_expr), sample.payload.to_bytes(), arrived, str(sample.encoding))
            )

    return got, client.declare_subscriber(expr, on_sample)


def _timing_errors(written: list, got: list) -> tuple[float, float, float, float]:
    """Inter-arrival error p50, p99, max and p99 drift (ms) of a replay against its file."""
    recorded_gaps = [(b[2] - a[2]) / 1e9 for a, b in itertools.pairwise(written)]
    replayed_gaps = [b[2] - a[2] for a, b in itertools.pairwise(got)]
    errors = sorted(abs(r - g) for r, g in zip(replayed_gaps, recorded_gaps, strict=True))
    drift = sorted(
        abs((g[2] - got[0][2]) - (w[2] - written[0][2]) / 1e9)
        for g, w in zip(got, written, strict=True)
    )
    return (
        errors[len(errors) // 2] * 1e3,
        errors[int(0.99 * len(errors))] * 1e3,
        errors[-1] * 1e3,
        drift[int(0.99 * len(drift))] * 1e3,
    )


def test_replay_reproduces_payloads_order_and_timing(router, client, spawn, tmp_path) -> None:
    path = tmp_path / "session.mcap"
    written = _write_session(path)
    # This VM's scheduler now and then stalls a sleeping thread by tens of ms (a plain 1 ms
    # sleep loop shows it too), and such a stall can span several of the 300 gaps. Each
    # attempt must reproduce payloads and order exactly; the timing must hold (99 % of
    # gaps within 5 ms, no drift) on one of up to three attempts.
    timings = []
    for _ in range(3):
        got, subscriber = _collect(client, "handover/**")
        proc = spawn("replay", str(path), "--connect", router)
        assert proc.popen.wait(60) == 0, proc.output()
        wait_for(lambda got=got: len(got) >= len(written), 5)
        subscriber.undeclare()
        assert [(k, p) for k, p, _, _ in got] == [(k, p) for k, p, _ in written]
        assert {e for _, _, _, e in got} == {
            "application/msgpack;handover.JointState/1",
            "application/msgpack;handover.CameraInfo/1",
        }
        median, p99, worst, drift = _timing_errors(written, got)
        print(f"inter-arrival error p50 {median:.3f} ms, p99 {p99:.3f} ms, max {worst:.3f} ms")
        timings.append((p99, drift))
        if p99 < 5.0 and drift < 5.0:
            break
    assert any(p99 < 5.0 and drift < 5.0 for p99, drift in timings), (
        f"(p99 inter-arrival error, p99 drift) per attempt, ms: {timings}"
    )


def test_replay_faster_for_another_robot_under_another_prefix(
    router, client, spawn, tmp_path
) -> None:
    path = tmp_path / "session.mcap"
    written = _write_session(path, count=100)
    got, subscriber = _collect(client, "lab2/**")
    started = time.monotonic()
    proc = spawn(
        "replay",
        str(path),
        "--connect",
        router,
        "--speed",
        "4",
        "--robot",
        "b2",
        "--prefix",
        "lab2",
        "--settle",
        "0.5",
    )
    assert proc.popen.wait(60) == 0, proc.output()
    elapsed = time.monotonic() - started
    wait_for(lambda: len(got) >= len(written), 5)
    subscriber.undeclare()
    span_s = (written[-1][2] - written[0][2]) / 1e9
    assert elapsed < span_s  # four times faster, start-up included
    assert got[0][0] == "lab2/b2/camera/info"
    for (key, payload, _, _), (old_key, old_payload, _) in zip(got, written, strict=True):
        assert key == old_key.replace("handover/gen3/", "lab2/b2/")
        message, original = schemas.decode(payload), schemas.decode(old_payload)
        assert message.robot == "b2"
        assert message.seq == original.seq and message.stamp_ns == original.stamp_ns
