#!/usr/bin/env python
"""Reproduce the paper's figures from the real Drake diagrams.

    python scripts/reproduce_paper.py --out out/                   # the paper's cascade (default)
    python scripts/reproduce_paper.py --mode contact --out out/    # the arm touches the environment
    python scripts/reproduce_paper.py --robot panda --out out/     # the cascade on the Franka Panda

One pipeline for every robot and mode: ``diagrams.run.scenario.run_scenario`` (calibrate, design,
certified run, certificate check) then ``diagrams.results.report.write_report`` (every file from the
result), then the summary on stdout (4 significant digits, relative errors in %, labelled
``[<robot> <mode>]``) and ``wrote DIR/``. Progress and notes go to stderr (``--quiet``: only ``note:``).

Writes, in ``--out``: fig3_impedance_gain.png, fig4_interaction_force.png, fig5_cost_to_go.png,
gain_error.png, cartesian.csv and metrics.json (``--part cartesian``: these alone, from the Cartesian
diagram alone); with ``--part joint`` / ``all`` (default: the full diagram once; its Cartesian loop gives
Figures 3-5, its joint loops Figures 6-7) also fig6_joint_positions.png, fig7_joint_errors.png,
joint.csv, dob_design.json and the diagram pictures diagram.{dot,svg,png} (what ran) and
diagram_controller.{dot,svg,png} (the DOB's loop alone); metrics.json holds the configuration and
the numbers plotted. ``--mode contact``
(docs/contact.md) writes contact.csv, fig_contact_policy.png and fig_contact_force.png instead of the
cascade's Cartesian files; ``--robot panda`` (docs/robots.md, needs ``pip install -e ".[robots]"``)
writes the same files for 7 joints and 3 axes (130 s by default).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys

from diagrams import cli
from diagrams.config import ScenarioConfig, read_config_file
from diagrams.results.report import summary_lines, write_error_metrics, write_report
from diagrams.results.diagram_picture import graphviz_available
from diagrams.wiring.robot_contact import robot_contact_scenario, with_period_calibration
from diagrams.run.robot_run import robot_scenario
from diagrams.run.lockstep import write_lcm_stop
from diagrams.run.scenario import check_scenario, run_scenario
from diagrams.studies.robustness import DOCUMENTED_ERRORS
from systems.panda_stops import SafetyStop
from systems.robot import RobotLoadError, example_robot_data_root, load_robot

ROBOTS = ("two_link", "panda")   # the named arms; any other: robot.preset "file" in a scenario file
GRAPHVIZ_NOTE = ("note: Graphviz 'dot' is not installed, so diagram*.svg/.png are simplified drawings "
                 "(install graphviz for the pictures with every port; README, optional system packages)")


def robot_option(text: str) -> str:
    """``--robot``: one of :data:`ROBOTS`; the refusal of any other name says how to load that arm
    (``systems.robot.RobotConfig``: ``preset "file"``, ``path``, ``end_effector_frame``; docs/robots.md)."""
    if text not in ROBOTS:
        raise argparse.ArgumentTypeError(
            f"expected one of {', '.join(map(repr, ROBOTS))}, got {text!r}; any other arm: leave out --robot and give "
            f'--config FILE, a scenario file with robot.preset "file", robot.path (its URDF or SDF file) and '
            f"robot.end_effector_frame (docs/robots.md)")
    return text


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = cli.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="out", help="output directory (default: out/)")
    parser.add_argument("--mode", choices=("paper", "contact"), default="paper",
                        help="paper: the paper's cascade (default); contact: the arm touches the environment and "
                             "the learner learns from measured force (docs/contact.md)")
    parser.add_argument("--robot", type=robot_option, metavar="{" + ",".join(ROBOTS) + "}", default=None,
                        help="two_link: the paper's arm (default); panda: the Franka Panda from example-robot-data "
                             "(docs/robots.md); without it, the config file's robot.preset decides (any other arm: "
                             'robot.preset "file" with robot.path and robot.end_effector_frame)')
    cli.add_scenario_options(parser)
    parser.add_argument("--part", choices=("cartesian", "joint", "all"), default="all",
                        help="cartesian: the Cartesian diagram alone: Figs. 3-5, gain_error.png, cartesian.csv and "
                             "metrics.json only; joint / all: the full diagram, Figs. 3-7, the joint files and the "
                             "diagram pictures (default all)")
    parser.add_argument("--transport", choices=("diagram", "lcm"), default="diagram",
                        help="diagram: one diagram holds the true plant (default); lcm: the controller as a Drake LCM "
                             "client of a simulated Panda over an in-process memq:// bus, in lock-step (--robot "
                             "panda, docs/hardware.md); also writes station.csv and metrics.json's transport")
    parser.add_argument("--meshcat", action="store_true",
                        help="also record an offline Meshcat animation to DIR/animation.html (joint / all)")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    return parser.parse_args(argv)


def _robot_of(args: argparse.Namespace) -> str:
    """The arm to run: ``--robot``, else the config file's ``robot.preset``, else ``two_link``."""
    if args.robot is not None:
        return args.robot
    if args.config:
        data = read_config_file(args.config)               # a syntax error names the file
        section = data.get("robot") if isinstance(data, dict) else None
        if isinstance(section, dict) and isinstance(section.get("preset"), str):
            return section["preset"]
    return "two_link"


def build_config(args: argparse.Namespace) -> ScenarioConfig:
    """The checked scenario of ``--mode`` / ``--robot`` / ``--config`` and the options (sets
    ``args.robot`` to the arm that runs)."""
    args.robot = _robot_of(args)
    if args.robot != "two_link" and args.part == "cartesian":
        raise cli.ConfigError(f"{args.robot} runs the whole diagram only (--part joint / all), got --part cartesian",
                              source="--part")
    args.part = "all" if args.part == "joint" else args.part   # the joint loops need the whole diagram
    base = None
    if args.robot != "two_link":
        if args.robot == "panda":
            try:
                example_robot_data_root()          # the optional package, before anything is written
            except RobotLoadError as error:
                raise cli.ConfigError(str(error), source="--robot" if args.config is None else args.config) from None
        # 3 axes; paper: 130 s; contact: the physical-scale medium, 251.4 s (the file's robot section picks the arm)
        base = robot_scenario("panda") if args.mode == "paper" else robot_contact_scenario("panda")
    config = cli.scenario_from_args(args, base=base)   # every check before anything is written
    if args.robot != "two_link":
        if args.mode == "contact" and not _sets_calibration(args):
            config = with_period_calibration(config)   # one damping period under the file's environment
        try:
            robot = load_robot(config.robot)       # the file, frames, base, joint counts
        except RobotLoadError as error:
            raise cli.ConfigError(str(error), source=args.config or "--robot") from None
        if args.mode == "contact":
            _check_contact_frame(config, robot, args)
    if args.mode == "contact" and args.seed is not None:   # --seed: the contact learner's exploration too
        config = dataclasses.replace(config, contact=dataclasses.replace(config.contact, exploration_seed=args.seed))
    try:
        check_scenario(config, args.mode, args.part, args.transport)
    except ValueError as error:
        field, _, detail = str(error).partition(": ")
        from_option = args.duration is not None and field == "duration"
        raise cli.ConfigError(detail or str(error), source="--duration" if from_option else args.config,
                              field=None if from_option or not detail else field) from None
    return config


def _sets_calibration(args: argparse.Namespace) -> bool:
    """Whether the config file sets ``contact.calibration_duration`` or ``dob.calibration_duration``."""
    data = read_config_file(args.config) if args.config else {}
    return any(isinstance(data.get(section), dict) and "calibration_duration" in data[section]
               for section in ("contact", "dob"))


def _check_contact_frame(config: ScenarioConfig, robot, args: argparse.Namespace) -> None:
    """``contact.frame`` must be a frame of the loaded arm (ConfigError naming the field)."""
    frame = config.contact.frame
    if frame is not None and not robot.nominal_plant.HasFrameNamed(frame):
        raise cli.ConfigError(f"no frame {frame!r} in the {config.robot.preset} model", source=args.config,
                              field="contact.frame")


def main(argv: list[str] | None = None) -> int:
    """Parse, build the checked config, run the one pipeline, write the report, print the summary
    (stdout; progress and notes on stderr, nothing but ``note:`` lines there under ``--quiet``)."""
    args = parse_args(argv)
    config = build_config(args)
    out = cli.make_output_directory(args.out)
    if args.part != "cartesian" and not graphviz_available():   # one line per run, not a warning per picture
        print(GRAPHVIZ_NOTE, file=sys.stderr)
    try:
        # the certified run's Cartesian side is simulated on the second core during the calibration
        # when the target replays it (docs/decisions.md: "The main job records in parallel")
        result = run_scenario(config, args.mode, args.part, quiet=args.quiet, parallel=True, transport=args.transport)
    except SafetyStop as error:
        # the controller stopped and held the arm (docs/hardware.md): station.csv and metrics.json say when
        path = write_lcm_stop(error, config, out)
        print(f"reproduce_paper: the controller stopped and held the arm: {error}\n(station.csv and {path}; "
              f"no figures written)", file=sys.stderr)
        return 2
    except DOCUMENTED_ERRORS as error:
        # a documented stop (docs/robustness.md): say it in one line and keep the provenance
        write_error_metrics(out / "metrics.json", config, args.mode, error)
        print(f"reproduce_paper: the run stopped with {type(error).__name__}: {error}\n"
              f"(configuration and error in {out / 'metrics.json'}; no figures written)", file=sys.stderr)
        return 2
    sections = write_report(result, out, meshcat=args.meshcat)   # (no animation without joint loops)
    for line in summary_lines(result, sections):
        print(line)
    print(f"wrote {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
