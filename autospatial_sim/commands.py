"""Subcommands that belong to the simulator package: `preview`."""
from __future__ import annotations

from autospatial_common.args import add_command


def register(sub) -> None:
    add_command(sub, "preview", "autospatial_sim.preview", "one headless episode: camera frames and a top-down plot")
