"""Configuration as nested dataclasses, overridden by ``section.field=value`` strings.

Every stage and scenario has a dataclass with documented fields and defaults; a run's
resolved configuration is written beside its results with :func:`to_dict`. Fields an
experiment derives from others (its resolve step sets them) cannot be overridden.

Each field declares what it may hold once, in its annotation: the type (``int``, ``float``,
``bool``, ``str``, a ``Literal`` of choices, a tuple of fixed or any length, a dict, or
``X | None``) and, for numbers, ``Annotated[int, Range(1, 64)]``. A ``float`` must be finite
unless its range's maximum is ``math.inf``. Rules between fields live in the dataclass's
``__post_init__`` and raise :class:`ConfigRule`. :func:`validate` checks a whole config;
:func:`apply_overrides` checks each value it sets, then the result.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from collections.abc import Mapping
from typing import Annotated, Any

from manipercept.errors import InputError


@dataclasses.dataclass(frozen=True)
class Range:
    """Inclusive bounds of a number field, or of each number in a tuple or dict field.

    Attributes:
        minimum: the smallest value allowed; None: no lower bound.
        maximum: the largest value allowed; None: no upper bound (but finite). ``math.inf``
            lets a float field be infinite.
    """

    minimum: float | None = None
    maximum: float | None = None

    def text(self) -> str:
        """The range as a phrase: ``in [1, 64]``, ``at least 0``, ``at most 1``."""
        if self.minimum is not None and self.maximum is not None:
            return f"in [{self.minimum:g}, {self.maximum:g}]"
        if self.minimum is not None:
            return f"at least {self.minimum:g}"
        return f"at most {self.maximum:g}" if self.maximum is not None else "any finite number"


# Upper bounds shared by many fields: pixel counts of the largest image a field allows
# (8192 x 8192), and seeds (numpy takes any, 32 bits are plenty and read well).
PIXEL_COUNT = Range(0, 8192 * 8192)
SEED = Range(0, 2**32 - 1)


class ConfigRule(ValueError):
    """A rule between fields of one config broken; raised by its ``__post_init__``.

    Args:
        keys: the fields the rule joins (names within that config).
        problem: what is wrong, naming them and their values.
    """

    def __init__(self, keys: tuple[str, ...], problem: str) -> None:
        self.keys = keys
        super().__init__(problem)


def require_order(config: Any, *pairs: str | tuple[str, str]) -> None:
    """Raises :class:`ConfigRule` unless each pair is ordered: a ``(low, high)`` pair of field
    names needs ``low <= high``; a single name, a ``(min, max)`` tuple field, ``min <= max``."""
    for pair in pairs:
        if isinstance(pair, str):
            low, high = getattr(config, pair)
            if low > high:
                raise ConfigRule((pair,), f"{pair} is (min, max): {low} must not exceed {high}")
        elif getattr(config, pair[0]) > getattr(config, pair[1]):
            raise ConfigRule(pair, f"{pair[0]} ({getattr(config, pair[0])}) must not exceed "
                                   f"{pair[1]} ({getattr(config, pair[1])})")


@dataclasses.dataclass(frozen=True)
class ConfigField:
    """One field a ``--set`` may name, as :func:`config_fields` lists it.

    Attributes:
        key: the dotted key.
        type: the type, as text (``int``, ``tuple[float, float]``, ``float | None``).
        default: the value in the config the list was made from.
        minimum, maximum: the declared range of the number (of each number in a tuple or
            dict); None where unbounded.
        choices: the allowed values of a ``Literal`` field (of each item of a tuple of them),
            else None.
    """

    key: str
    type: str
    default: Any
    minimum: float | None
    maximum: float | None
    choices: tuple[str, ...] | None

    def allowed(self) -> str:
        """What the field may hold, as a phrase (``in [1, 64]``, ``one of mean, obb``)."""
        if self.choices:
            return "one of " + ", ".join(self.choices)
        if self.minimum is not None or self.maximum is not None:
            return Range(self.minimum, self.maximum).text()
        if "float" in self.type or "int" in self.type:
            return "any finite number"
        return "true or false" if self.type == "bool" else "any text" if "str" in self.type else ""


def to_dict(config: Any) -> dict:
    """Nested plain dict of a dataclass config (JSON-ready)."""
    return dataclasses.asdict(config)


def valid_keys(config: Any, prefix: str = "") -> list[str]:
    """All dotted keys a ``--set`` may name."""
    return [key for key, _, _ in _leaves(config, prefix)]


def config_fields(config: Any) -> list[ConfigField]:
    """Every settable field of ``config`` with its type, current value, range and choices."""
    fields = []
    for key, hint, value in _leaves(config):
        hint, bounds = _unwrap(hint)
        choices = _choices(hint)
        fields.append(ConfigField(key, _type_name(hint), value, bounds.minimum if bounds else None,
                                  bounds.maximum if bounds else None, choices))
    return fields


def validate(config: Any, origin: str = "config") -> None:
    """Checks every field of a nested config against its declaration.

    Args:
        config: the dataclass config.
        origin: the first word of the error's source (``--set`` when the values came from
            the command line).

    Raises:
        InputError: naming the dotted key, the value and what it may be.
    """
    for key, hint, value in _leaves(config):
        _check(value, hint, key, origin)


def apply_overrides(config: Any, overrides: list[str], derived: Mapping[str, str] | None = None) -> Any:
    """Returns a copy of ``config`` with ``section.field=value`` overrides applied and validated.

    Each dataclass is rebuilt once with all its overrides (a later one of the same key wins),
    so the rules between its fields see the final values; the result is then checked whole
    (:func:`validate`).

    Args:
        config: the dataclass config.
        overrides: ``KEY=VALUE`` strings. A tuple or dict takes JSON (``[0.3, 0.4]``,
            ``{"red": [0.1, 0.2]}``); a tuple also takes ``0.3,0.4``; ``none`` or ``null``
            sets an optional field to None.
        derived: dotted key -> what it is derived from, for fields that are set from others
            (``pipeline.bin_geometry`` also covers ``pipeline.bin_geometry.floor_z``).

    Raises:
        InputError: for a malformed override, an unknown key (the message names the valid
            keys), a derived key (the message names its source), a value that does not parse
            as the field's type or lies outside its range or choices, or a broken rule between
            fields (the message names them).
    """
    keys = valid_keys(config)
    tree: dict[str, Any] = {}
    for override in overrides:
        if "=" not in override:
            raise InputError(f"--set {override}", "expected KEY=VALUE")
        key, text = override.split("=", 1)
        key = key.strip()
        for derived_key, source in (derived or {}).items():
            if key == derived_key or key.startswith(derived_key + "."):
                raise InputError(f"--set {key}", f"{derived_key} is derived from {source}, so it cannot be set")
        if key not in keys:
            raise InputError(f"--set {key}", "unknown key; valid keys: " + ", ".join(keys))
        *sections, name = key.split(".")
        node = tree
        for section in sections:
            node = node.setdefault(section, {})
        node[name] = text.strip()
    config = _rebuild(config, tree, "")
    validate(config, "--set")
    return config


def _rebuild(node: Any, tree: dict[str, Any], prefix: str) -> Any:
    """``node`` with the texts in ``tree`` (field name -> text, or -> subtree) set, built once."""
    hints = _hints(type(node))
    changes = {}
    for name, item in tree.items():
        key = prefix + name
        if isinstance(item, dict):
            changes[name] = _rebuild(getattr(node, name), item, key + ".")
        else:
            changes[name] = _parse(item, hints[name], key)
            _check(changes[name], hints[name], key, "--set")
    try:
        return dataclasses.replace(node, **changes)
    except ConfigRule as error:
        raise InputError("--set " + ", ".join(prefix + name for name in error.keys), str(error)) from None
    except ValueError as error:
        raise InputError("--set " + (prefix.rstrip(".") or ", ".join(changes)), str(error)) from None


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    """The field annotations of a dataclass, ``Annotated`` kept (evaluated once per class)."""
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls, include_extras=True)
    return _HINTS[cls]


def _leaves(config: Any, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """(dotted key, annotation, value) of every field that is not itself a dataclass."""
    hints = _hints(type(config))
    leaves = []
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            leaves.extend(_leaves(value, f"{prefix}{f.name}."))
        else:
            leaves.append((f"{prefix}{f.name}", hints[f.name], value))
    return leaves


def _unwrap(hint: Any) -> tuple[Any, Range | None]:
    """The type inside ``Annotated`` and its :class:`Range`, if any."""
    if typing.get_origin(hint) is Annotated:
        base, *extras = typing.get_args(hint)
        return base, next((extra for extra in extras if isinstance(extra, Range)), None)
    return hint, None


def _optional(hint: Any) -> Any | None:
    """``X`` of ``X | None``, else None."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        options = [arg for arg in typing.get_args(hint) if arg is not type(None)]
        if len(options) == 1 and len(typing.get_args(hint)) == 2:
            return options[0]
    return None


def _items(hint: Any, count: int) -> list[Any]:
    """The item types of a tuple annotation for ``count`` items."""
    args = typing.get_args(hint)
    if len(args) == 2 and args[1] is Ellipsis:
        return [args[0]] * count
    return [args[min(i, len(args) - 1)] for i in range(count)]


def _choices(hint: Any) -> tuple[str, ...] | None:
    inner = _optional(hint) or hint
    if typing.get_origin(inner) is typing.Literal:
        return typing.get_args(inner)
    if typing.get_origin(inner) is tuple:
        return _choices(typing.get_args(inner)[0])
    return None


def _type_name(hint: Any) -> str:
    hint, _ = _unwrap(hint)
    inner = _optional(hint)
    if inner is not None:
        return f"{_type_name(inner)} | None"
    origin = typing.get_origin(hint)
    if origin is typing.Literal:
        return "choice"
    if origin in (tuple, dict):
        args = ["..." if arg is Ellipsis else _type_name(arg) for arg in typing.get_args(hint)]
        return f"{origin.__name__}[{', '.join(args)}]"
    return hint.__name__


def _parse(text: str, hint: Any, key: str) -> Any:
    """The value ``text`` gives a field of type ``hint`` (its range is checked apart)."""
    hint, _ = _unwrap(hint)
    inner = _optional(hint)
    if inner is not None:
        return None if text.lower() in ("none", "null") else _parse(text, inner, key)
    if hint is bool:
        lowered = text.lower()
        if lowered in ("1", "true", "yes", "on"):
            return True
        if lowered in ("0", "false", "no", "off"):
            return False
        raise InputError(f"--set {key}", f"expected true or false, got {text!r}")
    if hint in (int, float):
        try:
            return hint(text)
        except ValueError:
            raise InputError(f"--set {key}", f"expected {_article(hint)}, got {text!r}") from None
    if typing.get_origin(hint) in (tuple, dict):
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            if typing.get_origin(hint) is dict:
                raise InputError(f"--set {key}", f"expected a JSON object, got {text!r}") from None
            value = [part.strip() for part in text.split(",") if part.strip()]
        return _from_json(value, hint, key)
    return text


def _from_json(value: Any, hint: Any, key: str) -> Any:
    """A parsed JSON value (or a comma-separated item) shaped as ``hint``: lists become
    tuples, texts are parsed as their item type, integers in float fields become floats."""
    hint, _ = _unwrap(hint)
    inner = _optional(hint)
    if inner is not None:
        return None if value is None else _from_json(value, inner, key)
    origin = typing.get_origin(hint)
    if origin is tuple and isinstance(value, list):
        return tuple(_from_json(item, item_hint, f"{key}[{i}]")
                     for i, (item, item_hint) in enumerate(zip(value, _items(hint, len(value)))))
    if origin is dict and isinstance(value, dict):
        return {name: _from_json(item, typing.get_args(hint)[1], f"{key}[{name!r}]") for name, item in value.items()}
    if isinstance(value, str) and hint in (bool, int, float):
        return _parse(value, hint, key)
    if hint is float and type(value) is int:
        return float(value)
    return value


def _article(hint: Any) -> str:
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}[hint]


def _check(value: Any, hint: Any, key: str, origin: str, bounds: Range | None = None) -> None:
    """Raises InputError unless ``value`` is of type ``hint`` and within its range."""
    hint, declared = _unwrap(hint)
    bounds = declared or bounds

    def fail(expected: str) -> InputError:
        return InputError(f"{origin} {key}", f"expected {expected}, got {value!r}")

    inner = _optional(hint)
    if inner is not None:
        if value is not None:
            _check(value, inner, key, origin, bounds)
        return
    origin_type = typing.get_origin(hint)
    if origin_type is typing.Literal:
        if value not in typing.get_args(hint):
            raise fail("one of " + ", ".join(map(str, typing.get_args(hint))))
    elif origin_type is tuple:
        if not isinstance(value, tuple):
            raise fail(f"a list ({_type_name(hint)})")
        args = typing.get_args(hint)
        if not (len(args) == 2 and args[1] is Ellipsis) and len(value) != len(args):
            raise fail(f"{len(args)} items")
        for i, (item, item_hint) in enumerate(zip(value, _items(hint, len(value)))):
            _check(item, item_hint, f"{key}[{i}]", origin, bounds)
    elif origin_type is dict:
        if not isinstance(value, dict):
            raise fail(f"a JSON object ({_type_name(hint)})")
        for name, item in value.items():
            _check(name, str, f"{key}[{name!r}]", origin)
            _check(item, typing.get_args(hint)[1], f"{key}[{name!r}]", origin, bounds)
    elif hint in (bool, str):
        if not isinstance(value, hint):
            raise fail(_article(hint))
    elif hint in (int, float):
        allowed = (int,) if hint is int else (int, float)
        if isinstance(value, bool) or not isinstance(value, allowed):
            raise fail(_article(hint))
        infinite_allowed = bounds is not None and bounds.maximum == math.inf
        if math.isnan(value) or (math.isinf(value) and not (infinite_allowed and value > 0)):
            raise fail("a finite number" + (" or inf" if infinite_allowed else ""))
        if bounds is not None and not ((bounds.minimum is None or value >= bounds.minimum)
                                       and (bounds.maximum is None or value <= bounds.maximum)):
            raise fail(f"a value {bounds.text()}")
    else:
        raise TypeError(f"{key}: a config field of type {hint} cannot be checked")
