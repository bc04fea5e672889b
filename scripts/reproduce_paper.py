#!/usr/bin/env python
"""Reproduce the paper's figures from the real Drake diagrams.

    python scripts/reproduce_paper.py --out out/                   # the paper's cascade (default)
    python scripts/reproduce_paper.py --mode contact --out out/    # the arm touches the environment
    python scripts/reproduce_paper.py --robot panda --out out/     # the cascade on the Franka Panda

``--mode contact`` (docs/contact.md) writes contact.csv, fig_contact_policy.png,
fig_contact_force.png, the joint figures and metrics.json; ``--robot panda`` (docs/robots.md, needs
``pip install -e ".[robots]"``) writes the files below for 7 joints and 3 axes (130 s by default).

Writes, in ``--out``: fig3_impedance_gain.png, fig4_interaction_force.png, fig5_cost_to_go.png,
gain_error.png, cartesian.csv (``--part cartesian``); fig6_joint_positions.png,
fig7_joint_errors.png, joint.csv, dob_design.json (``--part joint``); metrics.json with the
configuration and the numbers plotted. ``--part all`` (default) runs the full diagram once: its
Cartesian loop gives Figures 3-5, its joint loops Figures 6-7.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import warnings
from pathlib import Path

from diagrams import cli
from diagrams.build.cartesian import build_cartesian_diagram
from diagrams.config import ScenarioConfig, read_config_file
from diagrams.build.full import build_full_diagram
from diagrams.studies.robustness import DOCUMENTED_ERRORS
from diagrams.results.figures import (fig3_impedance_gain, fig4_interaction_force, fig5_cost_to_go, fig6_joint_positions,
                              fig7_joint_errors, gain_error_figure)
from diagrams.run.calibration import run_full
from diagrams.results.metrics import lmi_metrics
from diagrams.results.writers import write_cartesian_csv, write_joint_csv, write_metrics
from diagrams.run.simulate import run_cartesian
from diagrams.results.visualization import graphviz_available, record_animation, write_diagram_picture
from diagrams.run.calibration import check_calibration_duration
from diagrams.run.contact_run import reproduce_contact
from diagrams.run.robot_run import reproduce_robot, robot_scenario
from systems.robot import RobotLoadError, example_robot_data_root, load_robot


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = cli.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="out", help="output directory (default: out/)")
    parser.add_argument("--mode", choices=("paper", "contact"), default="paper",
                        help="paper: the paper's cascade (default); contact: the arm touches the environment and "
                             "the learner learns from measured force (docs/contact.md)")
    parser.add_argument("--robot", choices=("two_link", "panda"), default=None,
                        help="two_link: the paper's arm (default); panda: the Franka Panda from example-robot-data "
                             "(docs/robots.md); without it, the config file's robot.preset decides")
    cli.add_scenario_options(parser)
    parser.add_argument("--part", choices=("cartesian", "joint", "all"), default="all",
                        help="cartesian: Figs. 3-5 only; joint / all: the full diagram, Figs. 3-7 (default all)")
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
    if args.robot != "two_link" and (args.mode != "paper" or args.part != "all"):
        option = "--mode" if args.mode != "paper" else "--part"
        raise cli.ConfigError(f"{args.robot} runs the whole cascade only (--mode paper --part all), "
                              f"got {option} {getattr(args, option[2:])}", source=option)
    base = None
    if args.robot != "two_link":
        if args.robot == "panda":
            try:
                example_robot_data_root()          # the optional package, before anything is written
            except RobotLoadError as error:
                raise cli.ConfigError(str(error), source="--robot" if args.config is None else args.config) from None
        base = robot_scenario("panda")             # 3 axes, 130 s; the file's robot section picks the arm
    config = cli.scenario_from_args(args, base=base)   # every check before anything is written
    if args.robot != "two_link":
        try:
            load_robot(config.robot)               # the file, frames, base, joint counts
        except RobotLoadError as error:
            raise cli.ConfigError(str(error), source=args.config or "--robot") from None
    if args.mode == "paper":
        try:
            check_calibration_duration(config)
        except ValueError as error:
            field, detail = str(error).split(": ", 1)
            from_option = args.duration is not None and field == "duration"
            raise cli.ConfigError(detail, source="--duration" if from_option else args.config,
                                  field=None if from_option else field) from None
    if args.mode == "contact" and args.seed is not None:   # --seed: the contact learner's exploration too
        config = dataclasses.replace(config, contact=dataclasses.replace(config.contact, exploration_seed=args.seed))
    return config


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    config = build_config(args)
    out = cli.make_output_directory(args.out)
    try:
        if args.mode == "contact":
            reproduce_contact(config, out, quiet=args.quiet, meshcat=args.meshcat)
            print(f"wrote {out}/")
            return 0
        if args.robot != "two_link":
            reproduce_robot(config, out, quiet=args.quiet, meshcat=args.meshcat)
            print(f"wrote {out}/")
            return 0
        return _reproduce(args, config, out)
    except DOCUMENTED_ERRORS as error:
        # a documented stop (docs/robustness.md): say it in one line and keep the provenance
        if args.mode == "paper":   # contact mode writes its own metrics.json with the error
            write_metrics(out / "metrics.json", config, {"error": {"type": type(error).__name__,
                                                                    "message": str(error)}})
        print(f"reproduce_paper: the run stopped with {type(error).__name__}: {error}\n"
              f"(configuration and error in {out / 'metrics.json'}; no figures written)", file=sys.stderr)
        return 2


def _note_missing_graphviz(quiet: bool) -> None:
    """One line instead of a warning per picture when Graphviz is absent (README: optional packages)."""
    if graphviz_available():
        return
    warnings.filterwarnings("ignore", message="Graphviz 'dot' not found", category=UserWarning)
    if not quiet:
        print("note: Graphviz 'dot' is not installed, so diagram*.svg/.png are simplified drawings "
              "(install graphviz for the pictures with every port; README, optional system packages)", file=sys.stderr)


def _reproduce(args: argparse.Namespace, config: ScenarioConfig, out: Path) -> int:
    _note_missing_graphviz(args.quiet)
    sections: dict = {}
    if args.part == "cartesian":
        result = run_cartesian(config, include_lqr=True, quiet=args.quiet)
        sections["timing"] = {"cartesian_wall_s": result.wall_s}
        diagram = build_cartesian_diagram(config)[0]
    else:
        # the certified run's Cartesian side is simulated on the second core during the calibration
        # (docs/decisions.md: "The main job records in parallel")
        full = run_full(config, quiet=args.quiet, parallel=True)
        result = full.cartesian
        fig6_joint_positions(full, out / "fig6_joint_positions.png")
        fig7_joint_errors(full, out / "fig7_joint_errors.png")
        write_joint_csv(full, out / "joint.csv")
        with open(out / "dob_design.json", "w", encoding="utf-8") as handle:
            json.dump(full.design.to_json_dict(), handle, indent=2)
        sections["joint"] = {**full.metrics, "calibration": full.calibration}
        # the LMI certificate is the design's; whether it applies to this run is the run's own
        # measurement of w against the design's bounds (docs/decisions.md item 18)
        if hasattr(full.design, "verify"):
            sections["lmi"] = {**lmi_metrics(full.design), "applies_to_run": bool(full.metrics.get("certified", False))}
        else:
            sections["lmi"] = {"status": "none: dob.preset = 'paper' (printed gains, no LMI)", **full.design.summary()}
        sections["timing"] = {"full_wall_s": full.wall_s}
        diagram = build_full_diagram(config, full.design, full.model)[0]   # the scenario's diagram, for its picture
        controller_only = build_full_diagram(config, full.design, full.model, ("dob",), include_lqr=False)[0]
        write_diagram_picture(controller_only, out, "diagram_controller")   # the paper's Figure 1
        if args.meshcat:
            record_animation(full, out / "animation.html")
    if args.part in ("cartesian", "all"):
        fig3_impedance_gain(result, out / "fig3_impedance_gain.png")
        fig4_interaction_force(result, out / "fig4_interaction_force.png")
        fig5_cost_to_go(result, out / "fig5_cost_to_go.png")
        gain_error_figure(result, out / "gain_error.png")
        write_cartesian_csv(result, out / "cartesian.csv")
    pictures = write_diagram_picture(diagram, out, "diagram")
    sections["diagram_picture"] = {kind: path.name for kind, path in pictures.items()}
    sections = {"cartesian": result.metrics, **sections}
    write_metrics(out / "metrics.json", config, sections)
    if not args.quiet:
        for axis, entry in result.metrics.items():
            print(f"{axis}: " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                          for k, v in entry.items()), file=sys.stderr)
        if "joint" in sections:
            joint = sections["joint"]
            bound = joint.get("certified_bound")
            print(f"joint: rms after 5 s {joint['rms_error_after_5s']}, certified bound "
                  f"{'none (uncertified design)' if bound is None else f'{bound:.4g} rad'}", file=sys.stderr)
    print(f"wrote {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
