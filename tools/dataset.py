"""``handover dataset torque|fingertips``: build a training set (see each one's --help)."""

from tools.subcommands import run


def main(argv: list[str] | None = None) -> int:
    return run("dataset", argv)
