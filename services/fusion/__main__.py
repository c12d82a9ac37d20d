"""``handover fusion`` / ``python -m services.fusion``."""

import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import services.fusion as package
from common.flags import add_flags, field_names, given_flags
from common.process import parse_service_arguments, service_argument_parser
from common.session import ZenohSettings
from common.vocabulary import POLICIES, Policy
from services.fusion.config import FusionConfig
from services.fusion.force import ForceConfig
from services.fusion.service import Fusion


def build_config(policy: str, file: Path | None, overrides: dict[str, Any]) -> FusionConfig:
    """Defaults, then the JSON file's values, then the flags given (nested as the fields)."""
    values: dict[str, Any] = json.loads(file.read_text()) if file else {}
    force_values = dict(values.pop("force", {}))
    unknown = set(values) - field_names(FusionConfig)
    unknown |= {f"force.{k}" for k in set(force_values) - field_names(ForceConfig)}
    if unknown:
        raise ValueError(f"unknown settings in {file}: {sorted(unknown)}")
    overrides = dict(overrides)
    force_values |= overrides.pop("force", {})
    values |= overrides
    values["policy"] = policy
    return FusionConfig(**values, force=ForceConfig(**force_values))


def parse(argv: Sequence[str] | None) -> tuple[list[str], ZenohSettings, FusionConfig]:
    """The robots, the Zenoh settings and the configuration a command line asks for."""
    parser = service_argument_parser("fusion", (package.__doc__ or "").split("\n\n")[0])
    parser.add_argument("--policy", choices=[str(p) for p in POLICIES], default=Policy.FUSION)
    parser.add_argument("--config", type=Path, help="JSON file of settings (flags override)")
    add_flags(parser, FusionConfig)
    args, robots, settings = parse_service_arguments(parser, argv)
    try:
        config = build_config(args.policy, args.config, given_flags(args, FusionConfig))
    except (ValueError, TypeError, OSError) as error:
        parser.error(str(error))
    return robots, settings, config


def main(argv: Sequence[str] | None = None) -> int:
    return Fusion(*parse(argv)).run()


if __name__ == "__main__":
    sys.exit(main())
