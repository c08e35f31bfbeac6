"""Configuration as nested dataclasses, overridden by ``section.field=value`` strings.

Every stage and scenario has a dataclass with documented fields and defaults; a run's
resolved configuration is written beside its results with :func:`to_dict`. Fields an
experiment derives from others (its resolve step sets them) cannot be overridden.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from collections.abc import Mapping
from typing import Any

from manipercept.errors import InputError


def to_dict(config: Any) -> dict:
    """Nested plain dict of a dataclass config (JSON-ready)."""
    return dataclasses.asdict(config)


def valid_keys(config: Any, prefix: str = "") -> list[str]:
    """All dotted keys a ``--set`` may name."""
    keys = []
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            keys.extend(valid_keys(value, f"{prefix}{f.name}."))
        else:
            keys.append(f"{prefix}{f.name}")
    return keys


def _coerce(text: str, field_type: Any, key: str) -> Any:
    origin = typing.get_origin(field_type)
    if field_type is bool:
        lowered = text.lower()
        if lowered in ("1", "true", "yes", "on"):
            return True
        if lowered in ("0", "false", "no", "off"):
            return False
        raise InputError(f"--set {key}", f"expected true/false, got {text!r}")
    if field_type in (int, float, str):
        try:
            return field_type(text)
        except ValueError:
            raise InputError(f"--set {key}", f"expected {field_type.__name__}, got {text!r}") from None
    if origin is tuple or origin is list or field_type in (tuple, list):
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = [part for part in text.split(",") if part]
        args = typing.get_args(field_type)
        item_type = args[0] if args else float
        if item_type is Ellipsis or item_type is Any:
            item_type = float
        items = [_coerce(str(v), item_type, key) for v in value]
        return tuple(items) if (origin is tuple or field_type is tuple) else items
    if origin is typing.Union or str(origin) == "<class 'types.UnionType'>":
        options = [a for a in typing.get_args(field_type) if a is not type(None)]
        if text.lower() in ("none", "null"):
            return None
        return _coerce(text, options[0], key)
    if origin is typing.Literal:
        choices = typing.get_args(field_type)
        if text not in choices:
            raise InputError(f"--set {key}", f"expected one of {', '.join(map(str, choices))}, got {text!r}")
        return text
    raise InputError(f"--set {key}", f"cannot set a field of type {field_type}")


def apply_overrides(config: Any, overrides: list[str], derived: Mapping[str, str] | None = None) -> Any:
    """Returns a copy of ``config`` with ``section.field=value`` overrides applied.

    Args:
        config: the dataclass config.
        overrides: ``KEY=VALUE`` strings, applied in order.
        derived: dotted key -> what it is derived from, for fields that are set from others
            (``pipeline.bin_geometry`` also covers ``pipeline.bin_geometry.floor_z``).

    Raises:
        InputError: for a malformed override, an unknown key (the message names the valid
            keys), a derived key (the message names its source) or a value that does not
            parse as the field's type.
    """
    for override in overrides:
        if "=" not in override:
            raise InputError(f"--set {override}", "expected KEY=VALUE")
        key, text = override.split("=", 1)
        key = key.strip()
        for derived_key, source in (derived or {}).items():
            if key == derived_key or key.startswith(derived_key + "."):
                raise InputError(f"--set {key}", f"{derived_key} is derived from {source}, so it cannot be set")
        config = _replace_path(config, key.split("."), text.strip(), key, config)
    return config


def _replace_path(node: Any, path: list[str], text: str, key: str, root: Any) -> Any:
    names = {f.name: f for f in dataclasses.fields(node)}
    head = path[0]
    if head not in names or (len(path) > 1) != dataclasses.is_dataclass(getattr(node, head)):
        raise InputError(f"--set {key}", "unknown key; valid keys: " + ", ".join(valid_keys(root)))
    if len(path) == 1:
        hints = typing.get_type_hints(type(node))
        return dataclasses.replace(node, **{head: _coerce(text, hints[head], key)})
    child = _replace_path(getattr(node, head), path[1:], text, key, root)
    return dataclasses.replace(node, **{head: child})
