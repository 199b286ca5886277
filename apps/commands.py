"""Subcommands of the application layer: `generate`, `dagger`, `demo`."""
from __future__ import annotations

from autospatial_common.args import add_command


def register(sub) -> None:
    add_command(sub, "generate", "apps.generate", "generate a spatial VQA dataset from simulated episodes")
    add_command(sub, "dagger", "apps.dagger",
                "closed-loop data aggregation: the model drives, the oracle labels, retrain, evaluate")
    add_command(sub, "demo", "apps.demo",
                "the whole loop at small scale: data, tiny VLM, spatial bench, closed loop, report")
