"""Output files: paths checked before the work, atomic writes (write beside the target, then
rename, so nothing is left half-written), JSON that is always valid JSON, and reading a JSON
object (and its numbers) with the one-line errors."""

from __future__ import annotations

import json
import math
import os
import uuid
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeGuard


def check_output_file(path: str | Path, option: str) -> Path:
    """``path`` as a file a command can write, checked before the work starts.

    Args:
        path: the file to write (it may exist: it is replaced).
        option: the option that named it, the error's source (e.g. ``--out``).

    Raises:
        InputError: ``path`` is a folder, or its folder cannot be created or written in.
    """
    from manipercept.errors import InputError

    path = Path(path)
    if path.is_dir():
        raise InputError(option, f"'{path}' is a folder; expected a file name")
    _check_writable_parent(path, option)
    return path


def check_output_folder(path: str | Path, option: str) -> Path:
    """``path`` as a folder a command can write (and replace), checked before the work starts.

    Raises:
        InputError: ``path`` is a file, or it or its parent cannot be created or written in.
    """
    from manipercept.errors import InputError

    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(option, f"'{path}' is a file; expected a folder")
    _check_writable_parent(path, option)
    if path.is_dir():
        _probe_folder(path, option, path)
    return path


def _check_writable_parent(path: Path, option: str) -> None:
    """The nearest existing folder above ``path`` is a folder this process may write in."""
    from manipercept.errors import InputError

    above = path.absolute().parent
    while not above.exists():
        above = above.parent
    if not above.is_dir():
        raise InputError(option, f"cannot create '{path}': '{above}' is a file")
    _probe_folder(above, option, path)


def _probe_folder(folder: Path, option: str, target: Path) -> None:
    """Creates and removes a folder in ``folder``: the permission bits (``os.access``) do not
    tell, e.g. in /proc or on a read-only mount, whether anything can be created there."""
    import tempfile

    from manipercept.errors import InputError

    try:
        os.rmdir(tempfile.mkdtemp(prefix=".manipercept-probe-", dir=folder))
    except OSError as error:
        raise InputError(option, f"cannot write '{target}': cannot create anything in '{folder}' "
                                 f"({(error.strerror or str(error)).lower()})") from None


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


def atomic_write_json(path: str | Path, data: Any) -> Path:
    """Writes ``data`` as :func:`json_text` (NaN and infinities as ``null``), atomically."""
    return atomic_write_text(path, json_text(data) + "\n")


def json_text(data: Any, indent: int | None = 2) -> str:
    """``data`` as strict JSON: numpy scalars and arrays as numbers and lists, NaN and
    infinities as ``null`` (JSON has no such numbers), tuples as lists.

    Args:
        indent: as :func:`json.dumps`; None writes one line (a line of ``episodes.jsonl``).

    Raises:
        TypeError: a value that is none of these, a string, a bool or None.
    """
    return json.dumps(_plain_json(data), indent=indent, allow_nan=False)


def _plain_json(value: Any) -> Any:
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        value = value.tolist()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {key: _plain_json(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain_json(item) for item in value]
    if value is None or isinstance(value, (str, int)):
        return value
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
