"""Recorder sustained throughput with zero drops.

Target (issue 2): 10 robots' worth of 1 kHz joint states + 30 Hz colour + 30 Hz depth at
640×480, through a router, recorded without a single message lost. The load comes from one
loadgen process; the recorder's status and the finished file are both checked.

Run: .venv/bin/python -m bench.bench_recorder [--robots 10] [--duration 20]
"""

import argparse
import json
import re
import tempfile
import time
from pathlib import Path

from bench._harness import handover, result, router
from common import keys
from common.mcap_io import recording_summary
from common.session import ZenohSettings, open_session


def _status(session) -> dict:
    for reply in session.get(keys.RECORDER_STATUS, timeout=3):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
    return {}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--robots", type=int, default=10)
    parser.add_argument("--duration", type=float, default=20)
    parser.add_argument("--joint-rate", type=float, default=1000)
    parser.add_argument("--camera-rate", type=float, default=30)
    parser.add_argument("--compression", default="zstd", choices=("zstd", "lz4", "none"))
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench-recorder-"))
    out = work / "load.mcap"
    with router() as endpoint:
        session = open_session(ZenohSettings(connect=[endpoint]))
        recorder = handover(
            "record",
            "--connect",
            endpoint,
            "-o",
            str(out),
            "--compression",
            args.compression,
            log=work / "recorder.log",
        )
        while not _status(session).get("recording"):
            time.sleep(0.1)
        gen_log = work / "loadgen.log"
        started = time.monotonic()
        gen = handover(
            "loadgen",
            "--robots",
            str(args.robots),
            "--connect",
            endpoint,
            "--joint-rate",
            str(args.joint_rate),
            "--camera-rate",
            str(args.camera_rate),
            "--duration",
            str(args.duration),
            log=gen_log,
        )
        gen.wait(args.duration + 120)
        sent = int(re.search(r"sent (\d+) messages in ([\d.]+) s", gen_log.read_text())[1])
        span = float(re.search(r"sent (\d+) messages in ([\d.]+) s", gen_log.read_text())[2])
        deadline = time.monotonic() + 120
        while (status := _status(session)).get("received", 0) < sent:
            if time.monotonic() > deadline:
                break
            time.sleep(0.2)
        caught_up_s = time.monotonic() - started
        recorder.terminate()
        recorder.wait(120)
        session.close()
    summary = recording_summary(out)
    mb = status["recorded_bytes"] / 1e6
    file_mb = out.stat().st_size / 1e6
    expected = args.robots * (args.joint_rate + 2 * args.camera_rate) * span
    print(
        f"sent {sent} ({sent / span:.0f}/s, {expected:.0f} planned) in {span:.1f} s; "
        f"recorded {summary['messages']}; dropped {status['dropped']}; "
        f"{mb / span:.1f} MB/s payload; file {file_mb:.0f} MB; "
        f"recorder caught up {caught_up_s - span:.1f} s after the load ended"
    )
    result(
        robots=args.robots,
        sent=sent,
        recorded=summary["messages"],
        lost=sent - summary["messages"],
        dropped=status["dropped"],
        msgs_per_s=int(sent / span),
        payload_mb_per_s=round(mb / span, 1),
        file_mb=round(file_mb, 1),
        compression=args.compression,
        catch_up_s=round(caught_up_s - span, 2),
    )


if __name__ == "__main__":
    main()
