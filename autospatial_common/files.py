"""File I/O written once: atomic writes, strict JSON, JSON Lines with line-numbered errors."""
from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``path`` so that it either exists complete or not at all: a temporary file in the same
    folder, flushed to disk, then renamed over the target (rename is atomic on one file system)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """:func:`atomic_write_bytes` of UTF-8 text."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def partial_path(path: str | Path) -> Path:
    """A hidden sibling to write a large output into before renaming it over ``path`` (for writers
    that need a file name of their own, e.g. a Rerun recording)."""
    path = Path(path)
    return path.with_name(f".{path.stem}.partial{path.suffix}")


def json_safe(value: Any) -> Any:
    """``value`` with every NaN or infinite float replaced by None, so it serialises as strict JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def write_json(path: str | Path, value: Any, indent: int | None = 1) -> Path:
    """Atomically write strict JSON (NaN / infinity become null) with a final newline."""
    return atomic_write_text(path, json.dumps(json_safe(value), indent=indent, allow_nan=False) + "\n")


def read_lines(path: str | Path, error: type[Exception] = ValueError, *,
               comments: bool = False) -> list[tuple[int, str]]:
    """``(line number, line)`` of every non-blank line of a text file (``comments``: lines starting
    with ``#`` are skipped too); a file that cannot be read raises ``error`` naming it."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise error(f"{path}: cannot read ({getattr(err, 'strerror', None) or err})") from None
    return [(number, line) for number, line in enumerate(lines, 1)
            if line.strip() and not (comments and line.lstrip().startswith("#"))]


def read_jsonl(path: str | Path, error: type[Exception] = ValueError, *,
               comments: bool = False) -> list[tuple[int, Any]]:
    """``(line number, value)`` of every non-blank line of a JSON Lines file; a line that is not
    JSON raises ``error`` naming the file and line."""
    out = []
    for number, line in read_lines(path, error, comments=comments):
        try:
            out.append((number, json.loads(line)))
        except json.JSONDecodeError as err:
            raise error(f"{path}:{number}: not valid JSON ({err.msg})") from None
    return out


def read_json(path: str | Path, error: type[Exception] = ValueError, what: str = "JSON file") -> Any:
    """The value of a JSON file; a missing, unreadable or malformed file raises ``error`` naming it."""
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as err:
        raise error(f"{path}: cannot read {what} ({getattr(err, 'strerror', None) or err})") from None
    except json.JSONDecodeError as err:
        raise error(f"{path}: malformed {what} ({err})") from None


def read_number_table(path: str | Path, columns: int, error: type[Exception] = ValueError,
                      what: str = "numbers") -> list[list[float]]:
    """Rows of ``columns`` whitespace-separated finite numbers; any other non-blank line, or a file
    without rows, raises ``error`` naming the file and line."""
    rows = []
    for number, line in read_lines(path, error):
        try:
            values = [float(v) for v in line.split()]
        except ValueError:
            values = []
        if len(values) != columns or not all(map(math.isfinite, values)):
            raise error(f"{path}:{number}: expected {what} ({columns} numbers), got {line.strip()!r}")
        rows.append(values)
    if not rows:
        raise error(f"{path}: empty, no rows of {what}")
    return rows


def jsonl_text(rows: Iterable[Any]) -> str:
    """Compact JSON Lines text of ``rows``."""
    return "".join(json.dumps(r, separators=(",", ":")) + "\n" for r in rows)
