"""Atomic file writes (write beside the target, then rename, so nothing is left half-written),
and reading a JSON object (and its numbers) with the one-line errors."""

from __future__ import annotations

import json
import math
import os
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TypeGuard


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yields a temporary path beside ``path`` that is renamed to ``path`` on success.

    The temporary name keeps the extension, because OpenCV, Open3D and matplotlib choose
    the format from it. On an exception the temporary file is removed and ``path`` is left
    untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{uuid.uuid4().hex[:8]}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | Path, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def atomic_write_json(path: str | Path, data) -> Path:
    return atomic_write_text(path, json.dumps(data, indent=2, default=_jsonable) + "\n")


def _jsonable(value):
    """numpy scalars and arrays to plain JSON values."""
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def is_finite_number(value: object) -> TypeGuard[int | float]:
    """Whether a parsed JSON value is a finite number: not a bool (``true`` is an int in
    Python), string or null, not NaN or infinite, nor an integer beyond the float range."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # an integer of hundreds of digits
        return False


def read_text(path: str | Path, what: str = "text") -> str:
    """The UTF-8 text in ``path``; InputError when the file is missing or holds other bytes
    (``what`` names the format expected, e.g. "JSON")."""
    from manipercept.errors import InputError

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file is missing")
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as error:
        raise InputError(path, f"not {what} (not UTF-8 text: {error.reason} at byte {error.start})") from None


def read_json_object(path: str | Path, expected: str) -> dict:
    """The JSON object in ``path``; InputError when the file is missing, is not JSON, or holds
    something else than an object (``expected`` says what it should hold)."""
    from manipercept.errors import InputError

    try:
        data = json.loads(read_text(path, "valid JSON"))
    except json.JSONDecodeError as error:
        raise InputError(path, f"not valid JSON ({error})") from None
    if not isinstance(data, dict):
        raise InputError(path, f"expected {expected}")
    return data

