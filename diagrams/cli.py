"""Command-line plumbing shared by the scripts: one-line errors, checked numbers, scenario options.

Every script builds its parser with :class:`ArgumentParser` (adds ``--debug``; a usage mistake
raises :class:`~diagrams.config.ConfigError` instead of printing the usage), validates everything
(configuration file, options, output directory) before it writes anything, and runs its
``main(argv)`` through :func:`run`, which prints a configuration or usage mistake as one line
``error: <file or option>: <field>: <expected ..., got ...>`` on stderr and returns exit code 2
(``--debug``: the traceback instead).

Scenario options (``--config`` FILE: JSON, or YAML for ``.yaml`` / ``.yml`` (Drake's scenario-file
convention; :func:`diagrams.config.read_config_file`), ``--duration``, ``--seed``, ``--method``) are declared once in
:data:`SCENARIO_OPTIONS` as :class:`ScenarioOption` (flag -> dotted config field); a script adds
them with :func:`add_scenario_options` and gets the checked ``ScenarioConfig`` from
:func:`scenario_from_args`. A new scenario option is one more entry, e.g.
``ScenarioOption("--robot", "robot", "robot model", choices=("two_link", "panda"))``.
"""
from __future__ import annotations

import argparse
import math
import re
import sys
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

from diagrams.config import ConfigError, ScenarioConfig, config_from_dict, read_config_file
from systems.notes import route_drake_log_to_notes

__all__ = ["ArgumentParser", "ConfigError", "ScenarioOption", "SCENARIO_OPTIONS", "add_scenario_options",
           "scenario_from_args", "output_directory", "output_file", "make_output_directory", "run", "positive_float",
           "nonnegative_float", "positive_int", "nonnegative_int"]


# ----------------------------------------------------------------------------------------------
# option types: argparse shows their message as "--option: <message>"
# ----------------------------------------------------------------------------------------------
def _number(text: str, what: str, ok: Callable[[float], bool]) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if not (math.isfinite(value) and ok(value)):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text}")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0 (``--duration 5``)."""
    return _number(text, "a positive number", lambda v: v > 0)


def nonnegative_float(text: str) -> float:
    """A finite number >= 0."""
    return _number(text, "a number >= 0", lambda v: v >= 0)


def _integer(text: str, what: str, low: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text}")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1 (``--runs 100``)."""
    return _integer(text, "an integer >= 1", 1)


def nonnegative_int(text: str) -> int:
    """An integer >= 0 (``--seed 0``)."""
    return _integer(text, "an integer >= 0", 0)


# ----------------------------------------------------------------------------------------------
# parser
# ----------------------------------------------------------------------------------------------
class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose usage mistakes raise :class:`ConfigError` (``source`` =
    the option) and that has ``--debug``. Help text is shown as written (raw description)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)
        super().__init__(*args, **kwargs)
        self.add_argument("--debug", action="store_true", help="show the Python traceback of an error")

    def error(self, message: str) -> None:   # type: ignore[override]
        match = re.match(r"argument (\S+): (.*)", message)
        if match:
            option = match.group(1).split("/")[-1]
            raise ConfigError(match.group(2), source=option)
        raise ConfigError(message)


@dataclass(frozen=True)
class ScenarioOption:
    """A command-line option that overrides one scenario field: ``flag`` (``"--seed"``),
    ``field`` (dotted path in :class:`ScenarioConfig`, ``"exploration.seed"``), ``help``, and
    either ``type`` (an option type above) or ``choices``."""

    flag: str
    field: str
    help: str
    type: Callable[[str], Any] | None = None
    choices: tuple[str, ...] | None = None

    @property
    def dest(self) -> str:
        return self.flag.lstrip("-").replace("-", "_")


SCENARIO_OPTIONS: tuple[ScenarioOption, ...] = (
    ScenarioOption("--duration", "duration", "simulated seconds (default: two environment periods, 251.4 s)",
                   type=positive_float),
    ScenarioOption("--seed", "exploration.seed", "exploration seed (integer >= 0)", type=nonnegative_int),
    ScenarioOption("--method", "learner.method", "learner method (fixed: a constant impedance, its gain or design "
                   "in --config FILE's learner.fixed_gain / learner.fixed_design)",
                   choices=("lstdq", "vi_stat", "paper", "fixed")),
)


def add_scenario_options(parser: argparse.ArgumentParser, options: Sequence[ScenarioOption] = SCENARIO_OPTIONS,
                         *, config_help: str = "JSON or YAML (.yaml/.yml) file of scenario fields, nested by block "
                                                "(see README)") -> None:
    """Add ``--config FILE`` and one option per :class:`ScenarioOption` (default: not given)."""
    parser.add_argument("--config", default=None, metavar="FILE", help=config_help)
    for option in options:
        parser.add_argument(option.flag, dest=option.dest, type=option.type, choices=option.choices, default=None,
                            help=option.help)


def _nested(path: str, value: Any) -> dict:
    head, _, rest = path.partition(".")
    return {head: _nested(rest, value) if rest else value}


def scenario_from_args(args: argparse.Namespace, options: Sequence[ScenarioOption] = SCENARIO_OPTIONS,
                       cls: type = ScenarioConfig, base: Any = None) -> Any:
    """The checked scenario: ``base`` (default ``cls()``), then ``--config``'s file, then each given
    option. Raises :class:`ConfigError` naming the file (or the option) and the field."""
    config = cls() if base is None else base
    if getattr(args, "config", None):
        config = config_from_dict(cls, read_config_file(args.config), base=config, source=args.config)
    for option in options:
        value = getattr(args, option.dest, None)
        if value is not None:
            config = config_from_dict(cls, _nested(option.field, value), base=config, source=option.flag)
    return config


# ----------------------------------------------------------------------------------------------
# output directory
# ----------------------------------------------------------------------------------------------
def output_directory(path: str | Path, option: str = "--out") -> Path:
    """``path`` checked to be usable as an output directory (it or its parents may not exist yet,
    but none of them may be a file). Creates nothing: call :func:`make_output_directory` once
    every other check has passed."""
    out = Path(path)
    for candidate in (out, *out.parents):
        if candidate.exists() and not candidate.is_dir():
            where = "is a file" if candidate == out else f"is under {candidate}, which is a file"
            raise ConfigError(f"{out} {where}, expected a directory", source=option)
    return out


def output_file(path: str | Path, option: str) -> Path:
    """``path`` checked to be writable as a file later: not a directory, no parent is a file."""
    target = Path(path)
    if target.is_dir():
        raise ConfigError(f"{target} is a directory, expected a file name", source=option)
    for parent in target.parents:
        if parent.exists() and not parent.is_dir():
            raise ConfigError(f"{target} is under {parent}, which is a file", source=option)
    return target


def make_output_directory(path: str | Path, option: str = "--out") -> Path:
    """Create the (checked) output directory and return it."""
    out = output_directory(path, option)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ConfigError(f"cannot create {out}: {error.strerror}", source=option) from None
    return out


# ----------------------------------------------------------------------------------------------
# the wrapper every script's __main__ uses
# ----------------------------------------------------------------------------------------------
def run(main: Callable[[list[str] | None], int | None], argv: list[str] | None = None) -> int:
    """Run ``main(argv)``; a :class:`ConfigError` (configuration or usage mistake) becomes one line
    ``error: ...`` on stderr and exit code 2, or its traceback with ``--debug``. Drake's log records
    are ``note:`` lines from here on, once each (``systems.notes.route_drake_log_to_notes``)."""
    route_drake_log_to_notes()
    arguments = sys.argv[1:] if argv is None else argv
    try:
        return int(main(argv) or 0)
    except ConfigError as error:
        if "--debug" in arguments:
            traceback.print_exc()
        else:
            print(f"error: {error}", file=sys.stderr)
        return 2
