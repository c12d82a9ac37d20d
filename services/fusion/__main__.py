"""``handover fusion`` / ``python -m services.fusion``."""

import dataclasses
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import services.fusion as package
from common.service import parse_service_arguments, service_argument_parser
from common.session import ZenohSettings
from services.fusion.force import ForceConfig
from services.fusion.machine import POLICIES, FusionConfig
from services.fusion.service import Fusion

FLAGS = {  # FusionConfig field → type (each is also a --flag)
    "max_age_ms": float,
    "slop_ms": float,
    "queue_size": int,
    "pair_wait_ms": float,
    "input_timeout_ms": float,
    "vision_frames": int,
    "release_timeout_ms": float,
    "acting_timeout_ms": float,
    "max_skew_ms": float,
    "skew_frames": int,
    "clock_drift": float,
    "stall_gap_ms": float,
}
FORCE_FLAGS = {
    "threshold_n": float,
    "quiet_n": float,
    "min_duration_ms": float,
    "baseline_ms": float,
}


def build_config(policy: str, file: Path | None, overrides: dict[str, Any]) -> FusionConfig:
    """Defaults, then the JSON file's values, then the flags given."""
    values: dict[str, Any] = json.loads(file.read_text()) if file else {}
    force_values = dict(values.pop("force", {}))
    unknown = set(values) - {f.name for f in dataclasses.fields(FusionConfig)}
    unknown |= {f"force.{k}" for k in set(force_values) - set(FORCE_FLAGS) - {"baseline_gap_ms"}}
    if unknown:
        raise ValueError(f"unknown settings in {file}: {sorted(unknown)}")
    for name, value in overrides.items():
        if value is None:
            continue
        if name.startswith("force_"):
            force_values[name.removeprefix("force_")] = value
        else:
            values[name] = value
    values["policy"] = policy
    return FusionConfig(**values, force=ForceConfig(**force_values))


def parse(argv: Sequence[str] | None) -> tuple[list[str], ZenohSettings, FusionConfig]:
    """The robots, the Zenoh settings and the configuration a command line asks for."""
    parser = service_argument_parser("fusion", (package.__doc__ or "").split("\n\n")[0])
    parser.add_argument("--policy", choices=POLICIES, default="fusion")
    parser.add_argument("--config", type=Path, help="JSON file of settings (flags override)")
    for name, kind in FLAGS.items():
        parser.add_argument(f"--{name.replace('_', '-')}", type=kind, dest=name)
    for name, kind in FORCE_FLAGS.items():
        parser.add_argument(f"--force-{name.replace('_', '-')}", type=kind, dest=f"force_{name}")
    parser.add_argument("--no-early", action="store_true", help="act on full windows only")
    args, robots, settings = parse_service_arguments(parser, argv)
    overrides = {name: getattr(args, name) for name in FLAGS}
    overrides |= {f"force_{name}": getattr(args, f"force_{name}") for name in FORCE_FLAGS}
    if args.no_early:
        overrides["early"] = False
    try:
        config = build_config(args.policy, args.config, overrides)
    except (ValueError, TypeError, OSError) as error:
        parser.error(str(error))
    return robots, settings, config


def main(argv: Sequence[str] | None = None) -> int:
    return Fusion(*parse(argv)).run()


if __name__ == "__main__":
    sys.exit(main())
