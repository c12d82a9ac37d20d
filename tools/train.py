"""``handover train torque|fingertips``: train a model (see each one's --help)."""

from tools.subcommands import run


def main(argv: list[str] | None = None) -> int:
    return run("train", argv)
