"""The one report of a scenario run, for any robot x mode: :func:`write_report` writes every file from
what a :class:`diagrams.results.scenario_result.ScenarioResult` holds; :func:`summary_lines` is the
summary ``scripts/reproduce_paper.py`` prints; :func:`write_error_metrics` the provenance of a
documented stop.

Files in the output directory:

- the Cartesian part (:data:`CARTESIAN_PARTS`, by the type of ``result.cartesian``): the cascade's
  ``cartesian.csv``, ``fig3_impedance_gain.png``, ``fig4_interaction_force.png``, ``fig5_cost_to_go.png``,
  ``gain_error.png`` (any set of axes), or contact mode's ``contact.csv``, ``fig_contact_policy.png``,
  ``fig_contact_force.png``;
- the joint loops (unless ``--part cartesian``): ``fig6_joint_positions.png``, ``fig7_joint_errors.png``,
  ``joint.csv`` (n joints), ``dob_design.json``, ``animation.html`` with ``meshcat``, and the pictures
  (:func:`diagram_pictures`): ``diagram.{dot,svg,png}`` (the diagram that ran) and
  ``diagram_controller.{dot,svg,png}`` (the bounded DOB's loop alone, the paper's Figure 1: learner,
  reference, DOB controller, its plant and disturbance, without the twin and the baselines);
- ``metrics.json``: ``config`` (+ the mode's settings), the Cartesian section (``cartesian`` or
  ``contact``), and with the joint loops ``joint``, ``lmi``, ``robot`` (URDF arms), ``diagram_picture``;
  ``timing``;
- over LCM (``transport = "lcm"``): ``station.csv`` (the simulated Panda's log: t, q, the torque
  commands as received, their age) and ``metrics.json["transport"]``.
"""
from __future__ import annotations

import json
import math
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from diagrams.wiring.full import CONTROLLERS
from diagrams.wiring.robot import design_tau_max, robot_pd_gains
from diagrams.wiring.scenario import build_scenario_diagram
from diagrams.config import config_to_dict
from diagrams.results.animation import new_meshcat, record_animation, record_robot_animation
from diagrams.results.baselines import cascade_baselines
from diagrams.results.certificate import as_json
from diagrams.results.contact_figures import fig_contact_force, fig_contact_policy
from diagrams.results.contact_metrics import ContactResult, contact_metrics
from diagrams.results.diagram_picture import write_diagram_picture
from diagrams.results.figures import (fig3_impedance_gain, fig4_interaction_force, fig5_cost_to_go,
                                      fig6_joint_positions, fig7_joint_errors, gain_error_figure)
from diagrams.results.metrics import CartesianResult, lmi_metrics
from diagrams.results.scenario_result import ScenarioResult
from diagrams.results.transport import write_station_csv
from diagrams.results.writers import write_cartesian_csv, write_contact_csv, write_joint_csv, write_metrics

CASCADE_FIGURES = ("fig3_impedance_gain.png", "fig4_interaction_force.png", "fig5_cost_to_go.png", "gain_error.png")
CONTACT_FIGURES = ("fig_contact_policy.png", "fig_contact_force.png")
JOINT_FIGURES = ("fig6_joint_positions.png", "fig7_joint_errors.png")
#: the Graphviz warning of ``write_diagram_picture``: the script says it once per run (a ``note:`` line)
GRAPHVIZ_WARNING = "Graphviz 'dot' not found"


# ----------------------------------------------------------------------------------------------
# the Cartesian part: one writer per result type
# ----------------------------------------------------------------------------------------------
def _cascade_part(cartesian: CartesianResult, out: Path) -> tuple[str, dict]:
    """The cascade's files; returns ``("cartesian", its metrics)`` with each axis' ``baselines``
    (:func:`diagrams.results.baselines.cascade_baselines`, computed here: for the run reported only)."""
    for draw, name in zip((fig3_impedance_gain, fig4_interaction_force, fig5_cost_to_go, gain_error_figure),
                          CASCADE_FIGURES):
        draw(cartesian, out / name)
    write_cartesian_csv(cartesian, out / "cartesian.csv")
    baselines = cascade_baselines(cartesian)
    return "cartesian", {axis: {**entry, "baselines": baselines[axis]} if axis in baselines else entry
                         for axis, entry in cartesian.metrics.items()}


def _contact_part(cartesian: ContactResult, out: Path) -> tuple[str, dict]:
    """Contact mode's files; returns ``("contact", its metrics)``."""
    section = contact_metrics(cartesian)
    write_contact_csv(cartesian, out / "contact.csv")
    fig_contact_policy(cartesian, out / CONTACT_FIGURES[0])
    fig_contact_force(cartesian, out / CONTACT_FIGURES[1])
    return "contact", section


#: result type of ``ScenarioResult.cartesian`` -> the writer of its files and metrics section
CARTESIAN_PARTS = {CartesianResult: _cascade_part, ContactResult: _contact_part}


# ----------------------------------------------------------------------------------------------
# metrics sections of the joint side
# ----------------------------------------------------------------------------------------------
def lmi_section(design, applies_to_run: bool) -> dict:
    """The ``"lmi"`` section: the design's own numpy re-check (vertex: ``lmi_metrics``; sector: its
    certificate's numbers), or the preset's summary when the gains have no LMI."""
    if not hasattr(design, "verify"):
        return {"status": "none: dob.preset = 'paper' (printed gains, no LMI)", **design.summary()}
    form = getattr(design, "certificate_form", "vertex")
    if form == "vertex":
        return {**lmi_metrics(design), "certificate": form, "applies_to_run": applies_to_run}
    certificate = design.verify()
    return {"status": "certified", "certificate": form, "lam": float(design.lam), "bound": float(design.bound),
            "solve_time_s": float(design.solve_time_s), "n_solves": int(design.n_solves),
            "wbar": as_json(design.wbar), "dbar": as_json(design.dbar), "tau_max": [float(v) for v in design.tau_max],
            "bound_form": design.bound_form, "bound_per_joint": design.bound_per_joint.tolist(),
            "observer_spectral_radius": float(certificate.observer_spectral_radius),
            "linear_region_margins_Nm": [float(v) for v in certificate.linear_region_margins],
            "lmi_min_eigenvalue": float(certificate.lmi_min_eigenvalue),
            "budget_margin": float(certificate.budget_margin),
            "closed_loop_spectral_radius": float(certificate.closed_loop_spectral_radius),
            "applies_to_run": applies_to_run}


def saturation_after(joint, seconds: float = 1.0) -> dict:
    """Fraction of samples after ``seconds`` [s] with any joint saturated, per loop (None: too short)."""
    start = int(round(seconds / joint.config.T))
    return {name: float(np.mean(np.any(log.saturation[start:] > 0.5, axis=1))) if len(log.saturation) > start
            else None for name, log in joint.loops.items()}


def robot_section(result: ScenarioResult) -> dict:
    """The ``"robot"`` section of a URDF arm: joints, end effector, q0, limits, the PD baseline's gains."""
    robot = result.robot
    return {"preset": result.config.robot.preset, "n_joints": robot.n, "joint_names": list(robot.joint_names),
            "end_effector_frame": robot.end_effector_frame, "q0": robot.q0.tolist(),
            "tau_limits_Nm": robot.tau_limits.tolist(), "tau_limits_source": robot.tau_limits_source,
            "design_tau_max_Nm": design_tau_max(result.config, robot).tolist(),
            **robot_pd_gains(robot, result.model).summary()}


def joint_sections(result: ScenarioResult) -> dict:
    """``joint`` (metrics, verdict, calibration; URDF arms: saturation after 1 s), ``lmi`` and, for a
    URDF arm, ``robot``."""
    joint = result.joint
    section = {**joint.metrics, "calibration": joint.calibration}
    if result.robot is not None:
        section["saturation_fraction_after_1s"] = saturation_after(joint)
    sections = {"joint": section, "lmi": lmi_section(joint.design, bool(joint.metrics.get("certified", False)))}
    if result.robot is not None:
        sections["robot"] = robot_section(result)
    return sections


def mode_settings(config, mode: str) -> dict:
    """What metrics.json's ``config`` holds besides the scenario: contact mode's learner and cost."""
    if mode != "contact":
        return {}
    return {"contact": config_to_dict(config.contact), "mode": "contact", "S": config.learner.S,
            "R": config.learner.R}


# ----------------------------------------------------------------------------------------------
# the report
# ----------------------------------------------------------------------------------------------
def _write_joint_files(result: ScenarioResult, out: Path, meshcat: bool) -> None:
    joint = result.joint
    fig6_joint_positions(joint, out / JOINT_FIGURES[0])
    fig7_joint_errors(joint, out / JOINT_FIGURES[1])
    write_joint_csv(joint, out / "joint.csv")
    exported = joint.design.to_json_dict()
    if "statement" in joint.metrics.get("peak", {}):       # the peak statement (docs/certificate.md)
        exported["peak"] = joint.metrics["peak"]["statement"]
    with open(out / "dob_design.json", "w", encoding="utf-8") as handle:
        json.dump(exported, handle, indent=2)
    if meshcat:
        write_animation(result, out / "animation.html")


def write_animation(result: ScenarioResult, path: Path) -> Path:
    """``animation.html``: the DOB loop's arm replayed offline in Meshcat (the two-link scene of
    :func:`~diagrams.results.animation.record_animation` or the URDF arm's
    :func:`~diagrams.results.animation.record_robot_animation`)."""
    cartesian = result.cartesian
    if isinstance(cartesian, ContactResult):
        learned = cartesian.loops["learned"]
        cartesian = SimpleNamespace(learned=SimpleNamespace(position=learned.x, force=learned.fe),
                                    sigma=cartesian.sigma)
    view = SimpleNamespace(config=result.config, loops=result.joint.loops, cartesian=cartesian)
    if result.robot is None:
        return record_animation(view, path, meshcat=new_meshcat())
    return record_robot_animation(view, result.robot, path, meshcat=new_meshcat())


def diagram_pictures(result: ScenarioResult) -> dict:
    """stem -> (the diagram to draw, its title) of a run with joint loops: ``diagram_controller`` (the
    bounded DOB's loop alone, named ``<the diagram's name>_dob_loop_alone``) and ``diagram`` (what ran); ``{}``
    for the Cartesian part alone (``--part cartesian`` writes its figures, CSV and metrics.json only)."""
    if result.joint is None:
        return {}
    config, design, model = result.config, result.design, result.model
    ran = build_scenario_diagram(config, design, model, CONTROLLERS, result.mode, None, result.robot)[0]
    alone = build_scenario_diagram(config, design, model, ("dob",), result.mode, False, result.robot)[0]
    alone.set_name(f"{alone.get_name()}_dob_loop_alone")
    if result.mode == "contact":
        what_ran = ("the diagram that ran: the learned loop in contact and its oracle twin, each with a bounded DOB "
                    "and its own plant" if config.contact.include_oracle else
                    "the diagram that ran: the learned loop in contact with the bounded DOB and its plant")
        figure_1 = ""
    else:
        what_ran = ("the diagram that ran: the learner and its LQR twin, one plant per controller "
                    "(bounded DOB, DOB off, PD + nominal gravity)")
        figure_1 = " (the paper's Figure 1)"
    alone_title = (f"the bounded DOB's loop alone{figure_1}: learner, reference, DOB controller, its plant and "
                   "disturbance; no twin, no baselines")
    return {"diagram_controller": (alone, alone_title), "diagram": (ran, what_ran)}


def write_report(result: ScenarioResult, out_dir: str | Path, meshcat: bool = False) -> dict:
    """Write every file of the module docstring into ``out_dir`` (created) from ``result``; returns
    the sections of metrics.json (without ``config``). ``meshcat``: also ``animation.html``.
    Graphviz's absence is not warned about here (the caller notes it once per run)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    name, section = CARTESIAN_PARTS[type(result.cartesian)](result.cartesian, out)
    sections = {name: section}
    if result.joint is not None:
        _write_joint_files(result, out, meshcat)
        sections.update(joint_sections(result))
    sections["timing"] = dict(result.timing)
    if result.station is not None:       # over LCM: what the simulated Panda received
        write_station_csv(result.station, out / "station.csv")
        sections["transport"] = result.transport
    pictures = {}
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=GRAPHVIZ_WARNING, category=UserWarning)
        for stem, (diagram, title) in diagram_pictures(result).items():
            pictures = write_diagram_picture(diagram, out, stem, title=title)
    if pictures:
        sections["diagram_picture"] = {kind: path.name for kind, path in pictures.items()}
    write_metrics(out / "metrics.json", result.config, sections, mode_settings(result.config, result.mode))
    return sections


def write_error_metrics(path: str | Path, config, mode: str, error: Exception) -> None:
    """metrics.json of a run that stopped with a documented ``error``: the configuration (and the
    mode's settings) and ``{"error": {"type", "message"}}``."""
    write_metrics(path, config, {"error": {"type": type(error).__name__, "message": str(error)}},
                  mode_settings(config, mode))


# ----------------------------------------------------------------------------------------------
# the summary: one convention for every robot and mode
# ----------------------------------------------------------------------------------------------
def number(value) -> str:
    """A value as the summary prints it: floats to 4 significant digits, trailing zeros kept (0.1980,
    1.020, 130.0, 1234; exactly zero as ``0``), ``None`` as ``none``, lists element-wise; integers
    (counts, sample indices) as they are."""
    if isinstance(value, bool) or value is None:
        return "none" if value is None else str(value).lower()
    if isinstance(value, float):
        if math.isnan(value) or math.isinf(value):
            return str(value)
        return "0" if value == 0.0 else f"{value:#.4g}".replace(".e", "e").rstrip(".")
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(number(v) for v in value) + "]"
    return str(value)


def _entry(key: str, value) -> str:
    """``key=value``; relative errors (``*_rel_error_*``, fractions) in percent."""
    if "rel_error" in key and isinstance(value, float):
        return f"{key}={number(100.0 * value)} %"
    return f"{key}={number(value)}"


def baselines_line(label: str, axis: str, baselines: dict) -> str:
    """``[label] baselines x (samples a-b, criterion / realized cost over the oracle's): learned loop (lstdq)
    1.001 / 1.020; best_constant 1.018 / 1.000; mean_environment unstable (radius 1.042); ...``."""
    start, stop = baselines["evaluation_window_samples"]
    parts = []
    for key, row in baselines.items():
        if not isinstance(row, dict):
            continue
        name = f"learned loop ({row['method']})" if key == "learned_loop" else key
        if row["stable"]:
            parts.append(f"{name} {number(row['oracle_criterion_ratio'])} / {number(row['realized_cost_ratio'])}")
        else:
            parts.append(f"{name} unstable (radius {number(row['max_spectral_radius'])})")
    return (f"{label} baselines {axis} (samples {start}-{stop}, oracle criterion / realized cost over the oracle's): "
            + "; ".join(parts))


def summary_lines(result: ScenarioResult, sections: dict) -> list[str]:
    """The summary of a run: one line per Cartesian axis (``[<robot> <mode>] <section> <axis>: ...``)
    and one for the joint loops (rms error after 5 s per loop [rad], the verdict, the bound [rad])."""
    label = f"[{result.label}]"
    name = "contact" if "contact" in sections else "cartesian"
    section = sections[name]
    lines = [f"{label} {name} {axis}: " + ", ".join(_entry(k, v) for k, v in entry.items() if not isinstance(v, dict))
             for axis, entry in section.items() if isinstance(entry, dict)]
    lines += [baselines_line(label, axis, entry["baselines"]) for axis, entry in section.items()
              if isinstance(entry, dict) and isinstance(entry.get("baselines"), dict)]
    common = {key: value for key, value in section.items() if not isinstance(value, dict)}
    if common:
        lines.append(f"{label} {name}: " + ", ".join(_entry(k, v) for k, v in common.items()))
    joint = sections.get("joint")
    if joint is not None:
        rms = ", ".join(f"{loop} {number(value)}" for loop, value in joint["rms_error_after_5s"].items())
        bound = joint.get("certified_bound")
        lines.append(f"{label} joint: rms error after 5 s [rad]: {rms}; certified {number(joint.get('certified'))}, "
                     f"bound {'none' if bound is None else number(float(bound)) + ' rad'}")
    return lines
