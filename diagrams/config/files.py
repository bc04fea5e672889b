"""Configuration files: JSON, or YAML for ``.yaml`` / ``.yml`` (Drake's scenario-file convention), read
strictly and loaded into a configuration dataclass (:func:`load_config`).

Every mistake of a file is one :class:`~diagrams.config.loader.ConfigError` naming it: a missing or
unreadable file, a syntax error (with its line and column), and a key given twice in one object or
mapping, which both parsers would otherwise accept with the last value winning
(``config.json: environment.Ke: duplicated key (lines 3 and 5)``, the dotted path of the key and
the lines of its first two occurrences).
"""
from __future__ import annotations

import json
import json.decoder
import json.scanner
from pathlib import Path
from typing import Any

import yaml
from pydrake.common.yaml import yaml_load

from diagrams.config.loader import ConfigError, config_from_dict

YAML_SUFFIXES = (".yaml", ".yml")


def _read_text(path: str | Path, kind: str) -> str:
    """The text of a configuration file; a missing or unreadable file is a one-line :class:`ConfigError`."""
    name = str(path)
    try:
        return Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError("no such file", source=name) from None
    except IsADirectoryError:
        raise ConfigError(f"is a directory, expected a {kind} file", source=name) from None
    except (OSError, UnicodeDecodeError) as error:
        raise ConfigError(f"cannot be read ({error.__class__.__name__}: {error})", source=name) from None


def _child_path(path: str, key: Any) -> str:
    """The dotted path of the mapping key ``key`` under ``path`` (``environment.Ke``; list items are
    written ``path[index]``, as the type checks do)."""
    return f"{path}.{key}" if path else str(key)


def _duplicated(path: str, key: Any, first_line: int, second_line: int, source: str) -> ConfigError:
    lines = f"lines {first_line} and {second_line}" if first_line != second_line else f"twice on line {first_line}"
    return ConfigError(f"duplicated key ({lines})", source=source, field=_child_path(path, key))


# ----------------------------------------------------------------------------------------------
# JSON
# ----------------------------------------------------------------------------------------------
def _json_key_line(text: str, value_start: int) -> int:
    """The line (1-based) of the key whose value starts at ``value_start``: JSON allows only
    whitespace and one ``:`` between a key's closing quote and its value, and a (strict) JSON string
    holds no line break, so the key is on the line of the last non-blank character before the colon."""
    index = text.rindex(":", 0, value_start) - 1
    while text[index] in " \t\n\r":
        index -= 1
    return text.count("\n", 0, index) + 1


class _DuplicateRecordingDecoder(json.JSONDecoder):
    """``json.JSONDecoder`` on the pure-Python scanner (the same grammar, values and errors as
    ``json.loads``) whose objects also note their duplicated keys in ``duplicates``: (the object,
    the key, the lines of its first and second occurrence). An object's pairs are parsed by
    ``json.decoder.JSONObject``, which scans each value once, in order, with the ``scan_once`` it is
    given: the positions of those scans are the values' starts, from which the keys' lines follow."""

    def __init__(self, *, duplicates: list, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.duplicates = duplicates
        self.parse_object = self._parse_object
        self.scan_once = json.scanner.py_make_scanner(self)   # reads self.parse_object

    def _parse_object(self, s_and_end, strict, scan_once, object_hook, object_pairs_hook, memo=None):
        text, starts = s_and_end[0], []

        def scan_value(string: str, index: int):
            starts.append(index)
            return scan_once(string, index)

        pairs, end = json.decoder.JSONObject(s_and_end, strict, scan_value, None, list, memo)
        result, first = dict(pairs), {}
        for (key, _), start in zip(pairs, starts):
            if key in first:
                self.duplicates.append((result, key, _json_key_line(text, first[key]), _json_key_line(text, start)))
            first.setdefault(key, start)
        return result, end


def _path_of(target: Any, value: Any, path: str = "") -> str | None:
    """The dotted path of the object ``target`` (by identity) inside the parsed ``value``, or None
    (an object that a later duplicate replaced is no longer in the data)."""
    if value is target:
        return path
    if isinstance(value, dict):
        children = ((_child_path(path, key), item) for key, item in value.items())
    elif isinstance(value, list):
        children = ((f"{path}[{index}]", item) for index, item in enumerate(value))
    else:
        return None
    for child, item in children:
        found = _path_of(target, item, child)
        if found is not None:
            return found
    return None


def _check_json_duplicates(data: Any, duplicates: list, source: str) -> None:
    """Raise the first duplicated key in the file (by the line of its second occurrence) among the
    objects still in ``data``; one always is: an object dropped with a replaced value has a parent
    whose duplicate is reported instead."""
    located = [(second, path, key, first) for obj, key, first, second in duplicates
               if (path := _path_of(obj, data)) is not None]
    if located:
        second, path, key, first = min(located, key=lambda entry: entry[0])
        raise _duplicated(path, key, first, second, source)


def read_json(path: str | Path) -> Any:
    """The parsed JSON of ``path``; a missing file, a syntax error (with line and column) or a
    duplicated key (with its dotted path and lines) is a one-line :class:`ConfigError` naming the file."""
    text = _read_text(path, "JSON")
    duplicates: list = []
    try:
        data = json.loads(text, cls=_DuplicateRecordingDecoder, duplicates=duplicates)
    except json.JSONDecodeError as error:
        raise ConfigError(f"invalid JSON: {error.msg}", source=f"{path}: line {error.lineno}, column {error.colno}") \
            from None
    _check_json_duplicates(data, duplicates, str(path))
    return data


# ----------------------------------------------------------------------------------------------
# YAML
# ----------------------------------------------------------------------------------------------
def _yaml_key(node: yaml.Node, constructor: yaml.constructor.SafeConstructor) -> Any:
    """The value a mapping key node stands for (``T``, ``"T"`` and ``'T'`` are one key); keys that
    are no plain scalar are compared by tag and text, collections not at all (a fresh object)."""
    if not isinstance(node, yaml.ScalarNode):
        return object()
    try:
        return constructor.construct_object(node)
    except yaml.YAMLError:      # a tag the safe constructor does not know (Drake's variants, "<<")
        return (node.tag, node.value)


def _yaml_duplicate(node: yaml.Node, path: str, constructor, visited: set) -> tuple | None:
    """(path, key, first line, second line) of the first duplicated mapping key under ``node`` in
    the order of the file, or None. Aliases are followed once (``visited``: node ids)."""
    if id(node) in visited:
        return None
    visited.add(id(node))
    if isinstance(node, yaml.MappingNode):
        lines: dict = {}
        for key_node, value_node in node.value:
            key, line = _yaml_key(key_node, constructor), key_node.start_mark.line + 1
            if key in lines:
                return path, key_node.value, lines[key], line
            lines[key] = line
            found = _yaml_duplicate(value_node, _child_path(path, key_node.value), constructor, visited)
            if found is not None:
                return found
    elif isinstance(node, yaml.SequenceNode):
        for index, item in enumerate(node.value):
            found = _yaml_duplicate(item, f"{path}[{index}]", constructor, visited)
            if found is not None:
                return found
    return None


def _check_yaml_duplicates(text: str, source: str) -> None:
    """Raise a duplicated mapping key of the YAML ``text`` (composed, not constructed: the node
    tree keeps every key with its line, where a loaded dict has kept the last value only)."""
    root = yaml.compose(text, Loader=yaml.SafeLoader)
    found = None if root is None else _yaml_duplicate(root, "", yaml.constructor.SafeConstructor(), set())
    if found is not None:
        raise _duplicated(*found, source)


def read_yaml(path: str | Path) -> Any:
    """The plain data (dicts, lists, numbers, strings) of the YAML file ``path``, read with Drake's
    loader (``pydrake.common.yaml.yaml_load``, the one ``yaml_load_typed`` uses for scenario files;
    root keys starting with ``_`` are dropped: YAML anchors). ``yaml_load_typed`` itself cannot
    build the frozen dataclasses (their tuple fields), so the data goes through the same strict
    checker as JSON (:func:`config_from_dict`). A syntax error is a one-line :class:`ConfigError`
    naming the file, line and column, a duplicated key one naming its dotted path and lines. YAML
    1.1 reads ``1e-3`` (no dot) as a string: write ``1.0e-3``; the checker says so."""
    text = _read_text(path, "YAML")
    try:
        if not text.strip():
            return {}
        _check_yaml_duplicates(text, str(path))
        return yaml_load(data=text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f"{path}: line {mark.line + 1}, column {mark.column + 1}" if mark is not None else str(path)
        problem = getattr(error, "problem", None) or str(error).splitlines()[0]
        raise ConfigError(f"invalid YAML: {problem}", source=where) from None


def read_config_file(path: str | Path) -> Any:
    """The parsed data of a configuration file: YAML for ``.yaml`` / ``.yml`` (:func:`read_yaml`),
    JSON otherwise (:func:`read_json`)."""
    return read_yaml(path) if Path(path).suffix.lower() in YAML_SUFFIXES else read_json(path)


def load_config(cls: type, path: str | Path | None = None, overrides: dict | None = None) -> Any:
    """``cls`` from an optional JSON or YAML file (:func:`read_config_file`), then optional overrides (same nested form); every mistake
    is a :class:`ConfigError` naming the file and the field."""
    config = cls()
    if path is not None:
        config = config_from_dict(cls, read_config_file(path), base=config, source=str(path))
    if overrides:
        config = config_from_dict(cls, overrides, base=config)
    return config
