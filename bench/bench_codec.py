"""Encode and decode (with full validation) rate per schema.

Run: .venv/bin/python -m bench.bench_codec
"""

import time

from bench._harness import result
from common import schemas
from tests.examples import HEAD, examples


def _realistic() -> list[schemas.Message]:
    """The examples, with images and windows at their real sizes."""
    out = []
    for message in examples():
        if isinstance(message, schemas.CompressedImage):
            message = schemas.CompressedImage(
                **HEAD, format="jpeg", width=640, height=480, data=bytes(60_000)
            )
        elif isinstance(message, schemas.DepthImage):
            message = schemas.DepthImage(
                **HEAD, width=640, height=480, encoding="16UC1", data=bytes(640 * 480 * 2)
            )
        out.append(message)
    return out


def _rate(fn, budget_s: float = 0.3) -> float:
    count, started = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - started) < budget_s:
        for _ in range(100):
            fn()
        count += 100
    return count / elapsed


def main() -> None:
    figures = {}
    print(f"{'schema':<22}{'bytes':>9}{'encode/s':>12}{'decode/s':>12}")
    for message in _realistic():
        name = type(message).__name__
        payload = schemas.encode(message)
        encode = _rate(lambda m=message: schemas.encode(m))
        message_type = type(message)
        decode = _rate(lambda p=payload, t=message_type: schemas.decode(p, t))
        print(f"{name:<22}{len(payload):>9}{encode:>12.0f}{decode:>12.0f}")
        figures[f"{name}_decode_per_s"] = int(decode)
        figures[f"{name}_encode_per_s"] = int(encode)
    result(**figures)


if __name__ == "__main__":
    main()
