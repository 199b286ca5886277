"""Open a recorded episode (.rrd) in the Rerun viewer, or say how to open it.

The native viewer starts where a window can open (a display, and the `rerun` binary that ships
with rerun-sdk). --web serves the web viewer instead, which also works over ssh. With
--no-viewer, or without a display, the command prints the file's summary (episode, outcome,
steps, entities) and the ways to open it elsewhere.
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import shutil
import subprocess
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

RRD_MAGIC = b"RRF"  # every .rrd starts with "RRF" and a format digit
WEB_PORT = 9090
GRPC_PORT = 9876  # where the web viewer fetches the data from; fixed by `rerun --web-viewer`
PROPERTIES = "/__properties"


class ReplayError(ValueError):
    """The file cannot be replayed; the message names the file and the reason."""


@dataclass
class RecordingSummary:
    """What a recording holds, read from the file with Rerun's RRD reader."""

    path: Path
    bytes: int
    recording_id: str
    application_id: str
    entities: list[str]
    timelines: list[str]
    steps: int  # distinct values on the `step` timeline
    step_range: tuple[int, int] | None
    sim_seconds: float | None  # last value on the `sim_time` timeline
    properties: dict[str, dict[str, Any]] = field(default_factory=dict)  # e.g. "episode", "outcome"

    def format(self) -> str:
        """A few lines for a terminal."""
        lines = [f"{self.path}  ({self.bytes / 1e6:.2f} MB, recording {self.recording_id})"]
        for name, values in sorted(self.properties.items()):
            shown = {k: v for k, v in values.items() if k != "start_time"}  # wall clock, not the episode's
            if shown:
                lines.append(f"  {name}: " + ", ".join(f"{k}={_short(v)}" for k, v in sorted(shown.items())))
        span = f" ({self.step_range[0]}..{self.step_range[1]})" if self.step_range else ""
        sim = f", {self.sim_seconds:.1f} s simulated" if self.sim_seconds is not None else ""
        lines.append(f"  steps: {self.steps}{span}{sim}; timelines: {', '.join(self.timelines) or 'none'}")
        lines.append(f"  entities ({len(self.entities)}): {', '.join(self.entities)}")
        return "\n".join(lines)


def _short(value: Any) -> str:
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def check_rrd(path: str | Path) -> Path:
    """The path if it is a readable Rerun recording file, else a `ReplayError` naming it."""
    path = Path(path)
    if not path.exists():
        raise ReplayError(f"{path}: no such file")
    if not path.is_file():
        raise ReplayError(f"{path}: not a file")
    with path.open("rb") as handle:
        head = handle.read(len(RRD_MAGIC))
    if head != RRD_MAGIC:
        raise ReplayError(f"{path}: not a Rerun recording (.rrd files start with {RRD_MAGIC!r}, "
                          f"this one with {head!r})")
    return path


def summarize(path: str | Path) -> RecordingSummary:
    """Read the file's first recording and summarise it; `ReplayError` if that fails."""
    from rerun.chunk import RrdReader

    path = check_rrd(path)
    try:
        reader = RrdReader(path)
        recordings = reader.recordings()
        if not recordings:
            raise ReplayError(f"{path}: holds no recording (only a blueprint?)")
        store = recordings[0]
        entities: set[str] = set()
        timelines: set[str] = set()
        steps: set[int] = set()
        sim_ns: list[int] = []
        properties: dict[str, dict[str, Any]] = {}
        for chunk in reader.stream(store=store):
            batch = chunk.to_record_batch()
            if chunk.entity_path.startswith(PROPERTIES):
                name = chunk.entity_path[len(PROPERTIES):].strip("/") or "recording"
                properties.setdefault(name, {}).update(_property_values(batch))
                continue
            entities.add(chunk.entity_path)
            timelines.update(chunk.timeline_names)
            if "step" in batch.schema.names:
                steps.update(v for v in batch.column("step").to_pylist() if v is not None)
            if "sim_time" in batch.schema.names:
                sim_ns.extend(v for v in batch.column("sim_time").cast("int64").to_pylist() if v is not None)
    except ReplayError:
        raise
    except Exception as err:  # the reader's errors (truncated, corrupt, newer format) name no file
        raise ReplayError(f"{path}: cannot be read as a Rerun recording: {err}") from err
    return RecordingSummary(
        path=path, bytes=path.stat().st_size, recording_id=store.recording_id, application_id=store.application_id,
        entities=sorted(entities), timelines=sorted(timelines), steps=len(steps),
        step_range=(min(steps), max(steps)) if steps else None,
        sim_seconds=max(sim_ns) / 1e9 if sim_ns else None, properties=properties,
    )


def _property_values(batch: Any) -> dict[str, Any]:
    values = {}
    for name in batch.schema.names:
        if name.startswith("rerun."):
            continue
        cell = batch.column(name).to_pylist()[-1]  # the latest static value wins
        values[name.removeprefix("RecordingInfo:")] = cell[0] if isinstance(cell, list) and len(cell) == 1 else cell
    return values


def viewer_binary() -> str | None:
    """The `rerun` viewer shipped with the installed rerun-sdk (same version as the recorder), else PATH's."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        bundled = Path(spec.origin).parent / ("rerun.exe" if os.name == "nt" else "rerun")
        if bundled.is_file() and os.access(bundled, os.X_OK):
            return str(bundled)
    return shutil.which("rerun")


def has_display(environ: Mapping[str, str] | None = None, platform: str | None = None) -> bool:
    """Whether a native window can open: always on macOS and Windows, with X11 or Wayland elsewhere."""
    environ = os.environ if environ is None else environ
    platform = sys.platform if platform is None else platform
    if platform == "darwin" or platform.startswith("win"):
        return True
    return bool(environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"))


def how_to_open(path: Path) -> str:
    """Ways to open the recording when no viewer can start here."""
    from rerun import __version__ as version

    return "\n".join([
        "To watch this replay:",
        f"  on a desktop with rerun-sdk=={version}:  rerun {path}",
        f"  in a browser, served from here:      autospatial-sim replay {path} --web",
        f"      (from another machine: ssh -L {WEB_PORT}:localhost:{WEB_PORT}"
        f" -L {GRPC_PORT}:localhost:{GRPC_PORT} HOST, then open http://localhost:{WEB_PORT})",
        f"  or drop the file on https://app.rerun.io/version/{version}/",
    ])


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `autospatial-sim replay` (registered by eval/cli.py)."""
    parser.add_argument("file", type=Path, metavar="FILE.rrd",
                        help="a recording written by `autospatial-sim evaluate --record` or eval.recorder")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--no-viewer", action="store_true",
                      help="only print the file's summary and how to open it; never start a viewer")
    mode.add_argument("--web", action="store_true",
                      help=f"serve the web viewer on http://localhost:{WEB_PORT} (data on port {GRPC_PORT}) "
                           "instead of opening a window; stop with Ctrl-C")
    parser.add_argument("--port", type=int, default=WEB_PORT, help=f"HTTP port for --web (default {WEB_PORT})")


def main(args: argparse.Namespace) -> int:
    """Run `autospatial-sim replay`; returns the exit status."""
    try:
        summary = summarize(args.file)
    except ReplayError as err:
        print(f"autospatial-sim replay: {err}", file=sys.stderr)
        return 2
    print(summary.format())
    if args.no_viewer:
        print(how_to_open(summary.path))
        return 0
    binary = viewer_binary()
    if binary is None:
        print("The `rerun` viewer binary was not found (it ships with rerun-sdk), so none was started.")
        print(how_to_open(summary.path))
        return 1 if args.web else 0  # --web asked for a server that cannot start
    if args.web:
        print(f"Serving the web viewer at http://localhost:{args.port} (Ctrl-C to stop)")
        return _run([binary, str(summary.path), "--web-viewer", "--web-viewer-port", str(args.port)])
    if not has_display():
        print("No display here (DISPLAY / WAYLAND_DISPLAY unset), so no viewer window was opened.")
        print(how_to_open(summary.path))
        return 0
    return _run([binary, str(summary.path)])


def _run(command: list[str]) -> int:
    try:
        return subprocess.call(command)
    except KeyboardInterrupt:
        return 130
