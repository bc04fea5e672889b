"""Scenario configuration: frozen, validated dataclasses nested by block, with JSON round trip.

A JSON (or YAML, ``.yaml`` / ``.yml``) file holds any subset of the fields, nested by block, with
the dataclass field names as keys, e.g. ``{"environment": {"Ke": 0.8}, "learner": {"gamma": 0.999}}``.
Loading is strict (:func:`config_from_dict`, :func:`load_config`): every value is checked against
its field's type before any block sees it, unknown keys name the closest valid key, a key given
twice is refused, and every mistake is a :class:`ConfigError` naming the file and the dotted field,
e.g. ``config.json: environment.Ke: expected a number, got the string "0.4"``.
:func:`config_to_dict` gives every effective parameter (for metrics.json).

Split by concern, every name importable from here:

- :mod:`diagrams.config.scenario`: :class:`ScenarioConfig` and its sections, :func:`config_to_dict`;
- :mod:`diagrams.config.loader`: :class:`ConfigError`, the type checks, :func:`config_from_dict`;
- :mod:`diagrams.config.files`: :func:`read_json`, :func:`read_yaml`, :func:`read_config_file`
  (duplicated keys refused with their lines), :func:`load_config`.
"""
from diagrams.config.files import YAML_SUFFIXES, load_config, read_config_file, read_json, read_yaml
from diagrams.config.loader import ConfigError, config_from_dict, describe_value
from diagrams.config.scenario import (DOB_PRESETS, PAPER_PERIOD_STEPS, PHYSICAL_CONTACT_DEFAULTS, CartesianConfig,
                                      DisturbanceConfig, DobConfig, EnvironmentConfig, FaultConfig, HardwareConfig,
                                      PdConfig, ScenarioConfig, config_to_dict)

__all__ = ["ScenarioConfig", "CartesianConfig", "EnvironmentConfig", "DobConfig", "DisturbanceConfig", "PdConfig",
           "FaultConfig", "HardwareConfig", "PHYSICAL_CONTACT_DEFAULTS", "PAPER_PERIOD_STEPS", "DOB_PRESETS",
           "config_to_dict", "ConfigError", "config_from_dict", "describe_value", "read_json", "read_yaml",
           "read_config_file", "load_config", "YAML_SUFFIXES"]
