"""Strict loading of a configuration dataclass from plain data (a parsed JSON or YAML file, overrides).

:func:`config_from_dict` checks every value against its field's type before any block sees it
(a quoted number is not a number, a boolean is not a number, a list has the right length and
nesting, a list of names holds strings, a section is an object), names the closest valid key for an unknown one, then runs the
dataclasses' own checks. Every mistake is a :class:`ConfigError` naming the file and the dotted
field, e.g. ``config.json: environment.Ke: expected a number, got the string "0.4"``.
"""
from __future__ import annotations

import dataclasses
import difflib
import json
import numbers
import re
import types
import typing
from typing import Any

import numpy as np


class ConfigError(ValueError):
    """A configuration or usage mistake, with where it came from and which field it concerns.

    ``source``: the file name as given (``"config.json"``) or the option (``"--duration"``);
    ``field``: the dotted field path (``"environment.Ke"``), or ``None``; ``detail``: what was
    expected and what was given. ``str(error)`` is ``"source: field: detail"`` (absent parts left
    out, and the field too when the detail already starts with it), the one line a script prints
    after ``error: ``.
    """

    def __init__(self, detail: str, *, source: str | None = None, field: str | None = None) -> None:
        self.detail, self.source, self.field = detail, source, field
        named = field is not None and (detail.startswith(field) or f"'{field}'" in detail)
        super().__init__(": ".join(part for part in (source, None if named else field, detail) if part))

    def located(self, source: str | None) -> "ConfigError":
        """The same error, attributed to ``source`` when it has none yet."""
        return self if self.source is not None or source is None else ConfigError(
            self.detail, source=source, field=self.field)


def describe_value(value: Any) -> str:
    """How a given value is shown in an error: ``the string "0.4"``, ``the boolean true``, ``a list of 3 items``."""
    if isinstance(value, str):
        return f"the string {json.dumps(value)}"
    if isinstance(value, bool):
        return f"the boolean {'true' if value else 'false'}"
    if value is None:
        return "null"
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, (list, tuple)):
        return f"a list of {len(value)} item{'s' if len(value) != 1 else ''}"
    return repr(value)


def _is_number(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _is_integer(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))


def _depth(value: Any) -> int:
    """Nesting depth of a default tuple: 1 for (0.0, 0.0), 2 for ((1.0,),)."""
    return 1 + _depth(value[0]) if isinstance(value, tuple) and value else int(isinstance(value, tuple))


class _Mismatch(Exception):
    """Internal: a value does not have the expected type (message: what was expected)."""


def _check_list(value: Any, depth: int, length: int | None, path: str) -> tuple:
    """A (nested) list of JSON numbers of ``depth`` levels as nested tuples of floats."""
    expected = "a list of numbers" if depth == 1 else "a list of lists of numbers"
    if length is not None:
        expected = f"a list of {length} numbers"
    if not isinstance(value, (list, tuple)):
        raise _Mismatch(expected)
    if length is not None and len(value) != length:
        raise _Mismatch(expected)
    items = []
    for index, item in enumerate(value):
        if depth > 1:
            try:
                items.append(_check_list(item, depth - 1, None, f"{path}[{index}]"))
            except _Mismatch as mismatch:
                raise ConfigError(f"expected {mismatch}, got {describe_value(item)}", field=f"{path}[{index}]") from None
        elif _is_number(item):
            items.append(float(item))
        else:
            raise ConfigError(f"expected a number, got {describe_value(item)}", field=f"{path}[{index}]")
    return tuple(items)


def _check_names(value: Any, path: str) -> tuple:
    """A list of names (``tuple[str, ...]`` fields: ``robot.scaled_links``, ``robot.welded_joints``,
    ``contact.axes``) as a tuple of strings; whether each name exists is the block's check (the
    robot's loader lists the names its file has)."""
    if not isinstance(value, (list, tuple)):
        raise _Mismatch("a list of names")
    for index, item in enumerate(value):
        if not isinstance(item, str):
            raise ConfigError(f"expected a name (a string), got {describe_value(item)}", field=f"{path}[{index}]")
    return tuple(value)


def _yaml_exponent_hint(value: Any) -> str:
    """A hint for ``1e-3`` read as a string by YAML 1.1 (no dot in the mantissa); '' otherwise."""
    if isinstance(value, str) and re.fullmatch(r"[-+]?\d+[eE][-+]?\d+", value.strip()):
        mantissa, _, exponent = value.strip().lower().partition("e")
        return f" (YAML reads {value} as a string: write {mantissa}.0e{exponent})"
    return ""


def _check_type(hint: Any, value: Any, default: Any, path: str) -> Any:
    """``value`` converted to the field type ``hint`` (float, int, str, tuple[...] of numbers,
    tuple[str, ...] of names, Optional, unions); raises :class:`_Mismatch` or :class:`ConfigError`."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        expected = []
        for option in (a for a in args if a is not type(None)):
            try:
                return _check_type(option, value, default, path)
            except _Mismatch as mismatch:
                expected.append(str(mismatch))
        expected += ["null"] if type(None) in args else []
        raise _Mismatch(" or ".join(expected))
    if hint is float:
        if not _is_number(value):
            raise _Mismatch("a number" + _yaml_exponent_hint(value))
        return float(value)
    if hint is int:
        if not _is_integer(value):
            raise _Mismatch("an integer")
        return int(value)
    if hint is str:
        if not isinstance(value, str):
            raise _Mismatch("a string")
        return value
    if origin is tuple and args and all(a is str for a in args if a is not Ellipsis):
        return _check_names(value, path)
    if hint is tuple or origin is tuple:
        fixed = args and Ellipsis not in args
        depth = _depth(default) if hint is tuple and isinstance(default, tuple) else 1
        return _check_list(value, max(depth, 1), len(args) if fixed else None, path)
    return value   # an unannotated or unusual type: left to the dataclass's own checks


def _field_of_message(message: str, cls: type, prefix: str) -> tuple[str | None, str]:
    """Map a validator message ("gamma must be in (0, 1), got 1.5") to its dotted field and the
    message with the section prefix added ("learner.gamma must be ...")."""
    match = re.match(r"([A-Za-z_][\w.]*)\b", message)
    if match:
        name = match.group(1)
        if prefix and name.startswith(prefix):       # already dotted ("environment.p_rest must ...")
            return name, message
        if name.split(".")[0] in {f.name for f in dataclasses.fields(cls)}:
            return prefix + name, prefix + message
    return (prefix.rstrip(".") or None), message


def _unknown_key(key: str, names: list[str], prefix: str) -> ConfigError:
    close = difflib.get_close_matches(key, names, n=1, cutoff=0.5) or \
        [n for n in names if n.lower() == key.lower()]
    hint = f"; did you mean '{prefix}{close[0]}'?" if close else f"; valid keys: {', '.join(names)}"
    return ConfigError(f"unknown configuration key '{prefix}{key}'{hint}", field=f"{prefix}{key}")


def config_from_dict(cls: type, data: dict, *, base: Any = None, prefix: str = "", source: str | None = None) -> Any:
    """Build ``cls`` from a nested dict, starting from ``base`` (default: ``cls()``).

    Every value is checked against the dataclass field type before any block sees it: numbers
    must be numbers (not strings, not booleans), integers integers, tuples lists of numbers of the
    right length and nesting, sections objects; unknown keys name the closest valid key. Then the
    dataclasses' own checks run; their errors are re-raised as :class:`ConfigError` naming the
    dotted field. ``source`` (a file name or option) prefixes every message.
    """
    try:
        return _from_dict(cls, data, base, prefix)
    except ConfigError as error:
        raise error.located(source) from error


def _from_dict(cls: type, data: Any, base: Any, prefix: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(f"expected an object, got {describe_value(data)}", field=prefix.rstrip(".") or None)
    base = base if base is not None else cls()
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    changes = {}
    for key, value in data.items():
        if key not in names:
            raise _unknown_key(key, names, prefix)
        current, path = getattr(base, key), f"{prefix}{key}"
        hint = hints.get(key)
        section = type(current) if dataclasses.is_dataclass(current) else hint if dataclasses.is_dataclass(hint) else None
        if section is not None:
            changes[key] = _from_dict(section, value, current if dataclasses.is_dataclass(current) else None,
                                      f"{path}.")
            continue
        try:
            changes[key] = _check_type(hint, value, current, path)
        except _Mismatch as mismatch:
            raise ConfigError(f"expected {mismatch}, got {describe_value(value)}", field=path) from None
    try:
        return dataclasses.replace(base, **changes)
    except (ValueError, TypeError) as error:
        if isinstance(error, ConfigError):
            raise
        field_path, message = _field_of_message(str(error), cls, prefix)
        blamed = _set_field_in_conflict(field_path, data, base, prefix)
        if blamed is not None:
            raise ConfigError(f"{blamed[1]} ({message})", field=blamed[0]) from error
        raise ConfigError(message, field=field_path) from error


def _set_field_in_conflict(field_path: str | None, data: dict, base: Any, prefix: str) -> tuple[str, str] | None:
    """When a block's check names a list field the file did *not* set (``arm.lengths must have one
    entry per link (1, the length of masses)``) while the file set a list of another length in the
    same section (``arm.masses: [1.0]``), the field to blame is the one the file set: returns its
    dotted path and what to do (set the fields of the old length too), else None."""
    name = field_path[len(prefix):] if field_path and field_path.startswith(prefix) else None
    unset = getattr(base, name, None) if name is not None and name not in data else None
    if not isinstance(unset, tuple):
        return None
    for key, value in data.items():
        if isinstance(value, (list, tuple)) and len(value) != len(unset):
            same = [f"{prefix}{f.name}" for f in dataclasses.fields(base) if f.name not in data
                    and isinstance(getattr(base, f.name), tuple) and len(getattr(base, f.name)) == len(unset)]
            return (f"{prefix}{key}", f"expected {len(unset)} entries like {', '.join(same)} (not set in this file), "
                                      f"got {len(value)}; give those {len(value)} entr{'y' if len(value) == 1 else 'ies'} each too")
    return None
