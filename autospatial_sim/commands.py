"""Subcommands that belong to the simulator package: `preview` and `generate`."""
from __future__ import annotations

import argparse
import importlib


def _add(sub, name: str, module: str, help_text: str) -> None:
    mod = importlib.import_module(module)
    parser = sub.add_parser(name, help=help_text, description=(mod.__doc__ or help_text).strip(),
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    mod.add_arguments(parser)
    parser.set_defaults(func=mod.main)


def register(sub) -> None:
    _add(sub, "preview", "autospatial_sim.preview", "one headless episode: camera frames and a top-down plot")
    try:
        _add(sub, "generate", "autospatial_sim.generate", "generate a spatial VQA dataset from simulated episodes")
    except ModuleNotFoundError as err:
        if err.name != "autospatial_sim.generate":
            raise
