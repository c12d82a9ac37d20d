"""``handover export FILE.mcap --foxglove OUT.mcap``: see :mod:`tools.foxglove_view`."""

from tools.foxglove_view import export_main as main

__all__ = ["main"]
