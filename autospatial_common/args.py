"""Command-line value checks shared by every subcommand (argparse ``type=`` callables).

Each rejects what is not a finite number in range with a message naming the value, so a bad
option ends the command before any work starts.
"""
from __future__ import annotations

import argparse
import importlib
import math


def _number(text: str, kind: type) -> float | int:
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, got {text!r}") from None
    if kind is float and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def positive_int(text: str) -> int:
    value = _number(text, int)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def non_negative_int(text: str) -> int:
    value = _number(text, int)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def positive_float(text: str) -> float:
    value = _number(text, float)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {value}")
    return value


def fraction(text: str) -> float:
    value = _number(text, float)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {value}")
    return value


def percent(text: str) -> int:
    value = _number(text, int)
    if not 1 <= value <= 100:
        raise argparse.ArgumentTypeError(f"must be in [1, 100], got {value}")
    return value


def field_of_view(text: str) -> float:
    value = _number(text, float)
    if not 10.0 <= value <= 170.0:
        raise argparse.ArgumentTypeError(f"must be in [10, 170] degrees, got {value}")
    return value


def csv_list(text: str) -> list[str]:
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise argparse.ArgumentTypeError("expected a comma-separated list")
    return items


def add_command(sub: argparse._SubParsersAction, name: str, module: str, help_text: str) -> argparse.ArgumentParser:
    """A subcommand from a module with ``add_arguments(parser)`` and ``main(args)``; its
    description is the module's docstring. Imported when the parser is built, so such modules
    keep their heavy imports (torch, rerun) inside ``main``."""
    mod = importlib.import_module(module)
    parser = sub.add_parser(name, help=help_text, description=(mod.__doc__ or help_text).strip(),
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    mod.add_arguments(parser)
    parser.set_defaults(func=mod.main)
    return parser
