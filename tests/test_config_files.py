"""Configuration files read by ``diagrams.config``: a key given twice in one JSON object or YAML mapping is
refused with its dotted path and the lines of both occurrences (both parsers would keep the last one
silently), and files without one read exactly as ``json.loads`` / Drake's ``yaml_load`` read them."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
from pydrake.common.yaml import yaml_load

from diagrams.config import ConfigError, ScenarioConfig, load_config, read_config_file, read_json, read_yaml


def _refusal(tmp_path: Path, name: str, text: str) -> ConfigError:
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(ConfigError) as caught:
        read_config_file(path)
    assert caught.value.source == str(path)
    return caught.value


@pytest.mark.parametrize("name, text, field, lines", [
    # JSON: top level, nested, a key on another line than its value, an escaped spelling of the same key
    ("a.json", '{\n  "T": 0.01,\n  "duration": 1.0,\n  "T": 0.02\n}\n', "T", "lines 2 and 4"),
    ("b.json", '{\n  "environment": {\n    "Ke": 0.4,\n    "Ke": 0.5\n  },\n  "learner": {}\n}\n',
     "environment.Ke", "lines 3 and 4"),
    ("c.json", '{"learner": {"gamma": 0.9},\n "dob": {"margin": 1.5,\n\n  "margin"\n   :\n 2.0}}', "dob.margin",
     "lines 2 and 4"),
    ("d.json", '{"environment": {"Ke": 0.4, "K\\u0065": 0.5}}', "environment.Ke", "twice on line 1"),
    ("e.json", '{"exosystem": {"sigma0": [[0.1], {"a": 1,\n "a": 2}]}}', "exosystem.sigma0[1].a", "lines 1 and 2"),
    # an object replaced by a later duplicate: the key that replaced it is reported (its inner duplicate is gone)
    ("f.json", '{"dob": {"wbar": 1.0, "wbar": 2.0},\n "dob": {}}', "dob", "lines 1 and 2"),
    # YAML: top level, nested, plain and quoted spellings of one key, flow mappings, a mapping in a list
    ("a.yaml", "T: 0.01\nduration: 1.0\nT: 0.02\n", "T", "lines 1 and 3"),
    ("b.yaml", "environment:\n  Ke: 0.4\n  Ce_offset: 0.1\n  \"Ke\": 0.5\nlearner: {}\n", "environment.Ke",
     "lines 2 and 4"),
    ("c.yml", "dob: {margin: 1.5, margin: 2.0}\n", "dob.margin", "twice on line 1"),
    ("d.yaml", "exosystem:\n  sigma0:\n    - [0.1]\n    - {a: 1,\n       a: 2}\n", "exosystem.sigma0[1].a",
     "lines 4 and 5"),
])
def test_duplicated_key_names_its_path_and_lines(tmp_path, name, text, field, lines):
    error = _refusal(tmp_path, name, text)
    assert error.field == field and error.detail == f"duplicated key ({lines})"
    assert str(error) == f"{tmp_path / name}: {field}: duplicated key ({lines})"


def test_load_config_refuses_a_duplicated_key(tmp_path):
    path = tmp_path / "scenario.yaml"
    path.write_text("duration: 0.5\nenvironment:\n  Ke: 0.8\n  Ke: 0.4\n")
    with pytest.raises(ConfigError, match=r"environment\.Ke: duplicated key \(lines 3 and 4\)"):
        load_config(ScenarioConfig, path)


def test_yaml_merge_keys_and_private_anchors_are_no_duplicates(tmp_path):
    """``<<: *anchor`` then an explicit key overrides the merged one (YAML's merge, not a duplicate); the
    same anchored mapping used twice is two mappings; root keys starting with _ are dropped (Drake)."""
    text = ("_defaults: &env\n  Ke: 0.4\n  Ce_offset: 0.2\n"
            "environment:\n  <<: *env\n  Ke: 0.8\n"
            "learner: {gamma: 0.98}\n")
    path = tmp_path / "merge.yaml"
    path.write_text(text)
    assert read_yaml(path) == yaml_load(data=text) == {"environment": {"Ke": 0.8, "Ce_offset": 0.2},
                                                       "learner": {"gamma": 0.98}}
    config = load_config(ScenarioConfig, path)
    assert config.environment.Ke == 0.8 and config.environment.Ce_offset == 0.2


def test_files_without_duplicates_read_as_the_parsers_read_them(tmp_path):
    """The JSON reader runs the standard library's own grammar (its pure-Python scanner): the same values
    and the same syntax errors as ``json.loads``."""
    text = json.dumps({"T": 0.01, "environment": {"Ke": 1e-3, "x0": [0, -0.0]}, "name": "caf\u00e9 \"q\"",
                       "nested": [[1, {"a": None, "b": True}], {}], "big": 12345678901234567890})
    path = tmp_path / "ok.json"
    path.write_text(text)
    assert read_json(path) == json.loads(text)
    path.write_text('{"environment": {"Ke": 0.4,}}')
    with pytest.raises(ConfigError, match=r"ok\.json: line 1, column 28: invalid JSON: Expecting property name"):
        read_json(path)
    yaml_text = "T: 0.01\nenvironment: {Ke: 1.0e-3, x0: [0, 0.0]}\nlist: [a, 'b', {c: 1}]\n"
    yaml_path = tmp_path / "ok.yaml"
    yaml_path.write_text(yaml_text)
    assert read_yaml(yaml_path) == yaml_load(data=yaml_text)
