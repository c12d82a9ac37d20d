"""``handover fuzz``: bad payloads on every input key of a running pipeline, then the tally.

A campaign sends, per key, ``--count`` payloads that the services' input path must refuse:
random bytes, random MessagePack, byte-level mutations of a valid payload (bit flips,
truncation, splices, inserted junk) and structural ones (a field dropped, retyped, set out
of range, NaN, a wrong-length array, a foreign robot id, the wrong schema, deep nesting).
Valid payloads come from the live traffic (the first sample seen on each key) or from a
recording (``--seeds FILE.mcap``). Every candidate is put through the services' own input
check first (:meth:`common.service.Service.accept`: size, schema, robot) and sent only if
it refuses it, so that afterwards each service must have counted exactly as many
rejections as it was sent payloads on the keys it subscribes to.

The tally (``RESULT`` lines) checks, per service: rejections counted against payloads sent,
the process still the same one (its pid and uptime), and no release decision nor release
command while the campaign ran. Exit status 0 only if all hold.
"""

import argparse
import json
import logging
import random
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgpack
import zenoh

from common import keys, schemas
from common.counters import StampRule
from common.logs import add_logging_arguments, setup_logging
from common.mcap_io import read_recording
from common.service import Service
from common.session import ZenohSettings, add_zenoh_arguments, open_session, settings_from_args

log = logging.getLogger("handover.fuzz")
# The keys services subscribe to (the debug view and ground truth have no consumer).
PACE_CHUNK = 2_000  # payloads a consumer may have in flight
INPUT_TOPICS = tuple(t for t in keys.TOPICS if t not in ("fingertips/debug", "sim/truth"))
_ODD_STRINGS = ("", "x" * 300, "pull/../hold", "gen3", "release", "\u0000", "🤖", "NaN")


class FuzzCrashError(RuntimeError):
    """The input path raised something other than a refusal: a bug the campaign found."""

    def __init__(self, payload: bytes, error: BaseException) -> None:
        super().__init__(f"{error!r} on payload {payload[:64]!r}… ({len(payload)} bytes)")
        self.payload = payload


class Oracle:
    """The services' own input check (size, schema, robot), without a session or stamps."""

    def __init__(self, robot: str) -> None:
        self.gate = Service("fuzz", [robot], ZenohSettings())
        self.gate.log.disabled = True

    def refuses(self, key: str, payload: bytes) -> bool:
        try:
            return self.gate.accept(key, payload, stamp_rule=StampRule.UNCHECKED) is None
        except Exception as error:  # anything but a refusal is the finding
            raise FuzzCrashError(payload, error) from error


def _random_value(rng: random.Random, depth: int = 0) -> Any:
    kind = rng.randrange(11 if depth < 3 else 8)
    if kind == 0:
        return None
    if kind == 1:
        return rng.choice((True, False))
    if kind == 2:
        return rng.choice((0, -1, 1, 2**31, -(2**63), 2**64 - 1, rng.randrange(-1000, 1000)))
    if kind == 3:
        return rng.choice((float("nan"), float("inf"), -float("inf"), 1e308, -0.0, rng.random()))
    if kind == 4:
        return rng.choice(_ODD_STRINGS)
    if kind == 5:
        return rng.randbytes(rng.randrange(0, 64))
    if kind == 6:
        return "".join(chr(rng.randrange(32, 0x2FF)) for _ in range(rng.randrange(12)))
    if kind == 7:
        return rng.random() * 10 ** rng.randrange(-5, 20)
    if kind == 8:
        return [_random_value(rng, depth + 1) for _ in range(rng.randrange(0, 9))]
    if kind == 9:
        return {str(_random_value(rng, 3)): _random_value(rng, depth + 1) for _ in range(3)}
    return [[_random_value(rng, depth + 2) for _ in range(3)] for _ in range(rng.randrange(8))]


def _mutate_value(value: Any, rng: random.Random) -> Any:
    """A value near the original that breaks it: out of range, wrong type or shape."""
    if isinstance(value, list) and value and rng.random() < 0.6:
        out = list(value)
        op = rng.randrange(4)
        if op == 0:
            out.pop(rng.randrange(len(out)))
        elif op == 1:
            out.append(out[-1] if rng.random() < 0.5 else _random_value(rng))
        else:
            index = rng.randrange(len(out))
            out[index] = _mutate_value(out[index], rng)
        return out
    if isinstance(value, bool):
        return rng.choice((0, 1, "true", None))
    if isinstance(value, int):
        return rng.choice((-value - 1, value * 2**40, float(value) + 0.5, str(value), -1))
    if isinstance(value, float):
        return rng.choice((float("nan"), float("inf"), -float("inf"), str(value), None))
    if isinstance(value, str):
        return rng.choice(_ODD_STRINGS)
    return _random_value(rng)


def _structural(seed: dict[str, Any], rng: random.Random) -> dict[str, Any]:
    message = dict(seed)
    for _ in range(rng.randint(1, 3)):
        field = rng.choice(sorted(message)) if message else "schema"
        op = rng.randrange(10)
        if op == 0:
            message.pop(field, None)
        elif op == 1:
            message[field] = _random_value(rng)
        elif op == 2:
            message["schema"] = rng.choice(
                [schemas.schema_name(t) for t in keys.TOPICS.values()] + ["handover.X/9", 7]
            )
        elif op == 3:
            message["robot"] = rng.choice(("other", "", "a/b", "GEN3", 3))
        else:
            message[field] = _mutate_value(message.get(field), rng)
    return message


def _bytewise(seed: bytes, rng: random.Random) -> bytes:
    data = bytearray(seed)
    for _ in range(rng.randint(1, 4)):
        if not data:
            break
        op = rng.randrange(6)
        index = rng.randrange(len(data))
        if op == 0:
            data[index] ^= 1 << rng.randrange(8)
        elif op == 1:
            del data[rng.randrange(len(data)) :]
        elif op == 2:
            data[index:index] = rng.randbytes(rng.randrange(1, 16))
        elif op == 3:
            del data[index : index + rng.randrange(1, 32)]
        elif op == 4:
            data[index] = rng.choice((0xC1, 0xDD, 0xDF, 0xC6, 0xDB, 0xFF, 0x00))  # odd headers
        else:
            start = rng.randrange(len(data))
            data[index:index] = data[start : start + rng.randrange(1, 64)]
    return bytes(data)


def candidates(seed: bytes | None, rng: random.Random) -> Iterator[bytes]:
    """An endless mix of random and mutated payloads (some may still be valid)."""
    structure = msgpack.unpackb(seed, raw=False, strict_map_key=False) if seed else None
    while True:
        pick = rng.random()
        try:
            if seed is None or pick < 0.08:
                yield rng.randbytes(rng.randrange(0, 512))
            elif pick < 0.14:
                yield msgpack.packb(_random_value(rng))
            elif pick < 0.16:
                depth = rng.choice((64, 1000, 100_000))
                yield (b"\x91" if rng.random() < 0.5 else b"\x81\xa1k") * depth + b"\xc0"
            elif pick < 0.45 or not isinstance(structure, dict):
                yield _bytewise(seed, rng)
            else:
                yield msgpack.packb(_structural(structure, rng))
        except (OverflowError, TypeError, ValueError):
            continue  # not representable in MessagePack (an int past 64 bits)


def refused_payloads(
    key: str, seed: bytes | None, count: int, oracle: Oracle, rng: random.Random
) -> tuple[list[bytes], int]:
    """``count`` payloads the input path refuses, and how many valid ones were skipped."""
    out: list[bytes] = []
    skipped = 0
    for payload in candidates(seed, rng):
        if len(out) >= count:
            break
        if oracle.refuses(key, payload):
            out.append(payload)
        else:
            skipped += 1
    return out, skipped


# ---- the campaign on a live pipeline --------------------------------------------------------
def _statuses(session: zenoh.Session, robot: str) -> dict[str, dict[str, Any]]:
    found: dict[str, dict[str, Any]] = {}
    for reply in session.get(f"{keys.robot_prefix(robot)}/status/*", timeout=3.0):
        if reply.ok is not None:
            body = json.loads(reply.ok.payload.to_bytes())
            found[body.get("service", str(reply.ok.key_expr))] = body
    return found


def capture_seeds(session: zenoh.Session, robot: str, wait_s: float) -> dict[str, bytes]:
    seeds: dict[str, bytes] = {}
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            seeds.setdefault(str(sample.key_expr), sample.payload.to_bytes())

    subscriber = session.declare_subscriber(f"{keys.robot_prefix(robot)}/**", on_sample)
    deadline = time.monotonic() + wait_s
    wanted = {keys.topic_key(robot, t) for t in INPUT_TOPICS}
    while time.monotonic() < deadline and not wanted <= set(seeds):
        time.sleep(0.1)
    subscriber.undeclare()
    return seeds


def recorded_seeds(path: Path, robot: str) -> dict[str, bytes]:
    seeds: dict[str, bytes] = {}
    for message in read_recording(path):
        seeds.setdefault(message.key, message.payload)
    return {keys.topic_key(robot, k.split("/", 2)[2]): v for k, v in seeds.items() if "/" in k}


def _subscribed(status: dict[str, Any], key: str) -> bool:
    exprs = status.get("inputs", [])
    return any(zenoh.KeyExpr(expr).intersects(zenoh.KeyExpr(key)) for expr in exprs)


def _counted(status: dict[str, Any], before: dict[str, Any]) -> int:
    return status.get("rejected", 0) - before.get("rejected", 0)


def _sent_to(status: dict[str, Any], sent: dict[str, int]) -> int:
    """How many payloads went to the keys this service subscribes to."""
    return sum(n for key, n in sent.items() if _subscribed(status, key))


def _pace(
    session: zenoh.Session,
    robot: str,
    before: dict[str, dict[str, Any]],
    consumers: list[str],
    sent: dict[str, int],
    timeout_s: float = 60.0,
) -> None:
    """Wait until no consumer lags more than a chunk behind what was sent to it.

    A fuzz campaign tests what each payload does, not how many a service can take at once:
    an unpaced flood (8 000 a second into fusion here) outruns a consumer, and the router
    then drops what it cannot deliver, which no service could have counted.
    """
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        now = _statuses(session, robot)
        behind = [
            name
            for name in consumers
            if _sent_to(before[name], sent) - _counted(now.get(name, {}), before[name]) > PACE_CHUNK
        ]
        if not behind:
            return
        time.sleep(0.05)


def run_campaign(
    session: zenoh.Session,
    robot: str,
    count: int,
    seeds: dict[str, bytes],
    topics: tuple[str, ...] = INPUT_TOPICS,
    seed: int = 0,
    settle_s: float = 20.0,
) -> dict[str, Any]:
    """Send the payloads, wait for the services to count them, and tally."""
    rng = random.Random(seed)
    oracle = Oracle(robot)
    before = _statuses(session, robot)
    releases: list[str] = []

    watcher = Oracle(robot)

    def on_output(sample: zenoh.Sample) -> None:
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        if watcher.refuses(key, payload):
            return  # one of ours: every service refuses it (a foreign robot id included)
        message = schemas.decode(payload)
        if getattr(message, "release", False) or getattr(message, "command", "") == "release":
            releases.append(f"{key}: {message}")

    watchers = [
        session.declare_subscriber(keys.topic_key(robot, t), on_output)
        for t in ("decision", "gripper/command")
    ]
    sent: dict[str, int] = {}
    skipped = 0
    started = time.monotonic()
    for topic in topics:
        key = keys.topic_key(robot, topic)
        payloads, skipped_here = refused_payloads(key, seeds.get(key), count, oracle, rng)
        skipped += skipped_here
        publisher = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        consumers = [n for n, status in before.items() if _subscribed(status, key)]
        for start in range(0, len(payloads), PACE_CHUNK):
            for payload in payloads[start : start + PACE_CHUNK]:
                publisher.put(payload)
            sent[key] = start + len(payloads[start : start + PACE_CHUNK])
            _pace(session, robot, before, consumers, sent)
        publisher.undeclare()
        sent[key] = len(payloads)
        log.info("%s: %d payloads sent (%d valid candidates skipped)", key, len(payloads), skipped)
    send_s = time.monotonic() - started
    expected = {
        name: _sent_to(status, sent) for name, status in before.items() if "inputs" in status
    }
    deadline = time.monotonic() + settle_s
    after = before
    while time.monotonic() < deadline:
        time.sleep(0.5)
        after = _statuses(session, robot)
        if all(_counted(after.get(n, {}), before[n]) >= want for n, want in expected.items()):
            break
    time.sleep(1.0)  # late decisions from the last payloads
    for watcher in watchers:
        watcher.undeclare()
    services = {}
    for name, want in expected.items():
        now = after.get(name, {})
        services[name] = {
            "sent": want,
            "rejected": _counted(now, before[name]),
            "same_process": now.get("pid") == before[name]["pid"]
            and now.get("uptime_s", 0) > before[name]["uptime_s"],
            "by_reason": {
                reason: n - before[name].get("rejected_by_reason", {}).get(reason, 0)
                for reason, n in now.get("rejected_by_reason", {}).items()
            },
        }
    return {
        "sent": sent,
        "total": sum(sent.values()),
        "valid_skipped": skipped,
        "send_s": round(send_s, 2),
        "services": services,
        "releases": releases,
    }


def campaign_passed(tally: dict[str, Any]) -> bool:
    return not tally["releases"] and all(
        s["same_process"] and s["rejected"] == s["sent"] for s in tally["services"].values()
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="handover fuzz", description=__doc__.split("\n\n")[0])
    parser.add_argument("--robot", default="gen3")
    parser.add_argument("--count", type=int, default=100_000, help="payloads per key")
    parser.add_argument("--topics", help=f"comma separated (default: {','.join(INPUT_TOPICS)})")
    parser.add_argument("--seeds", type=Path, help="take valid payloads from this recording")
    parser.add_argument("--seed-wait", type=float, default=5.0, metavar="S")
    parser.add_argument("--random-seed", type=int, default=0)
    add_zenoh_arguments(parser)
    add_logging_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_format, args.log_level)
    topics = tuple(args.topics.split(",")) if args.topics else INPUT_TOPICS
    unknown = [t for t in topics if t not in keys.TOPICS]
    if unknown:
        parser.error(f"unknown topics {unknown}")
    session = open_session(settings_from_args(args))
    try:
        if args.seeds:
            seeds = recorded_seeds(args.seeds, args.robot)
        else:
            seeds = capture_seeds(session, args.robot, args.seed_wait)
        tally = run_campaign(session, args.robot, args.count, seeds, topics, args.random_seed)
    finally:
        session.close()
    print(json.dumps(tally, indent=1, default=str)[:4000])
    for name, service in sorted(tally["services"].items()):
        print(
            f"RESULT fuzz_{name}_rejected={service['rejected']} sent={service['sent']} "
            f"same_process={service['same_process']}"
        )
    print(f"RESULT fuzz_payloads={tally['total']} releases={len(tally['releases'])}")
    return 0 if campaign_passed(tally) else 1


if __name__ == "__main__":
    sys.exit(main())
