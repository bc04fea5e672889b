"""The one pipeline (``scripts/reproduce_paper.py`` -> ``run_scenario`` -> ``write_report``) for every robot x
mode that exists: the files, CSV headers and metrics.json keys each writes, and the summary convention.

Each combination runs once (2 s, the calibration included) as the main job does, in a subprocess with
``--quiet`` and no Graphviz on PATH (the two-link ones with ``--meshcat``: Drake's Meshcat must not
announce itself on stderr). The expected lists below are those of the separate pipelines before
they were merged (same files, columns and keys), plus the additions docs/decisions.md item 50 lists:
``lmi.certificate`` for the two-link arm; for contact mode ``joint.csv``, ``dob_design.json``,
``diagram_controller.*`` and the ``lmi`` section, which every joint side now writes.
"""
from __future__ import annotations

import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.robots import needs_panda

ROOT = Path(__file__).resolve().parents[1]
PICTURES = {f"{stem}.{kind}" for stem in ("diagram", "diagram_controller") for kind in ("dot", "svg", "png")}
JOINT_FILES = {"fig6_joint_positions.png", "fig7_joint_errors.png", "joint.csv", "dob_design.json", "metrics.json"}
CASCADE_FILES = {"fig3_impedance_gain.png", "fig4_interaction_force.png", "fig5_cost_to_go.png", "gain_error.png",
                 "cartesian.csv"}
CONTACT_FILES = {"fig_contact_policy.png", "fig_contact_force.png", "contact.csv"}

JOINT_KEYS = {"bounds_source", "calibration", "certificate", "certified", "certified_bound",
              "dob_inside_certified_bound_after_entry", "entry_time_s", "initial_state_in_ellipsoid",
              "max_error_after_5s", "max_torque_Nm", "rms_error_after_5s", "unmatched_F_max", "peak"}
#: what an uncertified run's joint section adds (the reasons, the design's bound kept apart)
UNCERTIFIED_JOINT_KEYS = {"certificate_reasons", "uncertified_design_bound", "dob_inside_certified_bound_after_5s"}
#: a note of the LMI solver's log (systems.lmi_solve.solver_notes): each message once per process
SOLVER_NOTE = re.compile(r'note: the (?:vertex|sector)-form LMI design: the LMI solver reported "([^"]+)" \(\d+ times?; ')
VERTEX_LMI_KEYS = {"applies_to_run", "bound", "budget_margin", "certificate", "dbar", "ebar", "lam",
                   "linear_region_margins_Nm", "max_lmi_eigenvalue", "max_vertex_spectral_radius", "n_solves",
                   "n_vertices", "observer_spectral_radius", "solve_time_s", "solver", "solver_statuses", "status",
                   "tau_max", "wbar", "bound_form", "bound_per_joint"}
SECTOR_LMI_KEYS = {"applies_to_run", "bound", "budget_margin", "certificate", "closed_loop_spectral_radius", "dbar",
                   "lam", "linear_region_margins_Nm", "lmi_min_eigenvalue", "n_solves", "observer_spectral_radius",
                   "solve_time_s", "status", "tau_max", "wbar", "bound_form", "bound_per_joint",
                   "ebar", "mu_e", "rbar", "mu_r"}   # the unmatched inputs the sector design takes (decision 126)
CASCADE_AXIS_KEYS = {"cost_ratio_vs_lqr", "evaluation_window_samples", "force_rms_N", "gain_rel_error_final",
                     "gain_rel_error_max", "gain_rel_error_median", "max_reference_step_all_m",
                     "max_reference_step_m", "steps_to_1pct", "x_final_m", "baselines"}
CONTACT_AXIS_KEYS = {"policy_rel_error_median", "policy_rel_error_max", "policy_rel_error_final",
                     "cost_ratio_vs_oracle", "max_reference_step_m", "max_reference_step_all_m", "tip_tracking_rms_m",
                     "force_mean_N", "oracle_force_mean_N", "measured_minus_true_force_std_N", "x_final_m", "baselines"}
#: metrics.json's per-axis ``baselines`` (docs/adaptation_study.md): the window and criterion, then one entry per policy
BASELINE_KEYS = {"evaluation_window_samples", "criterion_stride_samples", "eta0", "learned_loop", "best_constant",
                 "mean_environment", "misestimated_x0.2", "misestimated_x0.5", "misestimated_x2", "misestimated_x5"}
BASELINE_ENTRY_KEYS = {"gain", "oracle_criterion_ratio", "stable", "max_spectral_radius", "realized_cost_ratio"}
CONFIG_KEYS = {"T", "arm", "contact", "disturbance", "dob", "duration", "environment", "exosystem", "exploration",
               "faults", "gamma", "hardware", "integrator_accuracy", "learner", "max_joint_speed", "max_wall_s", "nominal_arm",
               "pd", "reference_filter_hz", "robot"}


def _cascade_csv(axes: str) -> list[str]:
    header = ["t"] + [f"{p}_{a}" for a in axes for p in ("Ce", "Ke")]
    header += [f"{p}_{a}" for p in ("x", "sigma", "fe") for a in axes]
    header += [f"L{j}_{a}" for a in axes for j in (1, 2)] + [f"L{j}_lqr_{a}" for a in axes for j in (1, 2)]
    return header + [f"cost_to_go_{a}" for a in axes]


def _joint_csv(n: int, baselines: tuple = ("nodob", "pd")) -> list[str]:
    idx = range(1, n + 1)
    header = ["t"] + [f"{p}{j}" for p in ("q", "qr", "e", "tau") for j in idx]
    header += [f"Fhat{j}" for j in range(1, 2 * n + 1)] + [f"sat{j}" for j in idx]
    return header + [f"e{j}_{suffix}" for suffix in baselines for j in idx]


CONTACT_CSV = ("t Ce_x Ke_x Ce_y Ke_y x_x x_y sigma_x sigma_y xr_x xr_y fe_x fe_y fe_measured_x fe_measured_y K1_x K2_x "
               "K1_y K2_y K1_oracle_x K2_oracle_x K1_oracle_y K2_oracle_y e1 e2").split()

#: name -> (options, robot x mode label, files, {csv: header}, {section: keys}, metrics.json config extras)
COMBINATIONS = {
    "two_link_paper": (("--meshcat",), "two_link paper", CASCADE_FILES | JOINT_FILES | PICTURES | {"animation.html"},
                       {"cartesian.csv": _cascade_csv("xy"), "joint.csv": _joint_csv(2)},
                       {"cartesian": {"x", "y"}, "joint": JOINT_KEYS | {"saturation_fraction", "recording"}, "lmi": VERTEX_LMI_KEYS,
                        "timing": {"full_wall_s", "kernels_compile_s"}, "diagram_picture": {"dot", "svg", "png"}}, set()),
    "two_link_contact": (("--mode", "contact", "--meshcat"), "two_link contact",
                         CONTACT_FILES | JOINT_FILES | PICTURES | {"animation.html"},
                         {"contact.csv": CONTACT_CSV, "joint.csv": _joint_csv(2, ())},
                         {"contact": {"evaluation_window_samples", "x", "y"},
                          "joint": JOINT_KEYS | {"inside_bound_after_5s", "lumped_disturbance", "max_torque_after_1s_Nm",
                                                 "saturation_after_1s", "saturation_fraction_after_1s"},
                          "lmi": VERTEX_LMI_KEYS, "timing": {"contact_wall_s", "kernels_compile_s"},
                          "diagram_picture": {"dot", "svg", "png"}}, {"R", "S", "mode"}),
    "panda_paper": (("--robot", "panda"), "panda paper", CASCADE_FILES | JOINT_FILES | PICTURES,
                    {"cartesian.csv": _cascade_csv("xyz"), "joint.csv": _joint_csv(7)},
                    {"cartesian": {"x", "y", "z"},
                     "joint": JOINT_KEYS | {"saturation_fraction", "saturation_fraction_after_1s", "recording"},
                     "lmi": SECTOR_LMI_KEYS,
                     "robot": {"end_effector_frame", "joint_names", "n_joints", "pd_Kd", "pd_Kp", "preset", "q0",
                               "tau_limits_Nm", "tau_limits_source", "design_tau_max_Nm", "pd_bandwidth_rad_s",
                               "pd_spectral_radius", "pd_margin_spectral_radius", "pd_gain_margin",
                               "pd_bandwidths_refused"},
                     "timing": {"full_wall_s", "kernels_compile_s"}, "diagram_picture": {"dot", "svg", "png"}}, set()),
}


def _path_without_dot() -> str:
    """PATH holding only the interpreter's directory, checked to have no Graphviz ``dot``."""
    directory = str(Path(sys.executable).parent)
    assert not (Path(directory) / "dot").exists()
    return directory


@pytest.fixture(scope="module", params=[pytest.param(name, marks=needs_panda) if name.startswith("panda")
                                        else name for name in COMBINATIONS])
def run(request, tmp_path_factory):
    name = request.param
    out = tmp_path_factory.mktemp(name) / "out"
    env = {**os.environ, "PATH": _path_without_dot(), "MPLBACKEND": "Agg"}
    process = subprocess.run([sys.executable, str(ROOT / "scripts" / "reproduce_paper.py"), "--out", str(out),
                              "--duration", "2", "--quiet", *COMBINATIONS[name][0]],
                             cwd=ROOT, env=env, timeout=900, capture_output=True, text=True)
    assert process.returncode == 0, process.stderr[-3000:]
    return name, out, process


def test_the_files_headers_and_metrics_keys_of_each_combination(run):
    name, out, _ = run
    _, _, files, headers, sections, extras = COMBINATIONS[name]
    assert {path.name for path in out.iterdir()} == files
    for csv_name, header in headers.items():
        with open(out / csv_name, encoding="utf-8") as handle:
            assert next(csv.reader(handle)) == header, csv_name
    metrics = json.loads((out / "metrics.json").read_text())
    assert list(metrics) == ["config", *sections]
    assert set(metrics["config"]) == CONFIG_KEYS | extras
    for section, keys in sections.items():
        if section == "joint" and not metrics["joint"]["certified"]:
            keys = keys | UNCERTIFIED_JOINT_KEYS     # a 2 s calibration may not cover the run (docs/certificate.md)
        assert set(metrics[section]) == keys, section
    cartesian = "contact" if "contact" in sections else "cartesian"
    axis_keys = CONTACT_AXIS_KEYS if cartesian == "contact" else CASCADE_AXIS_KEYS
    for axis in sections[cartesian] - {"evaluation_window_samples"}:
        assert set(metrics[cartesian][axis]) == axis_keys, axis
        baselines = metrics[cartesian][axis]["baselines"]
        assert set(baselines) == BASELINE_KEYS, axis
        assert set(baselines["learned_loop"]) == BASELINE_ENTRY_KEYS - {"gain"} | {"method"}
        for name in BASELINE_KEYS - {"evaluation_window_samples", "criterion_stride_samples", "eta0", "learned_loop"}:
            assert set(baselines[name]) == BASELINE_ENTRY_KEYS | ({"design"} if name != "best_constant" else set()), name
            assert isinstance(baselines[name]["stable"], bool)
            assert (baselines[name]["realized_cost_ratio"] is None) == (not baselines[name]["stable"]), name


SIGNIFICANT = re.compile(r"-?(\d+(?:\.\d*)?)(?:e[+-]?\d+)?$")
ENTRY = re.compile(r"(\w+)=(\[[^\]]*\]|[^,]+)")


def _significant_digits(token: str) -> int:
    """Significant digits of a printed number, its trailing zeros counted (the printer kept them)."""
    mantissa = SIGNIFICANT.match(token).group(1)
    return len(mantissa.replace(".", "").lstrip("0"))


def _check_printed(printed: str, value: float) -> None:
    """``printed`` is ``value`` rounded to 4 significant digits (half a unit of the 4th digit: 5e-4 relative),
    with all 4 printed (0.1980, not 0.198); exactly zero prints ``0``."""
    assert _significant_digits(printed) == (4 if value != 0 else 0), printed
    assert abs(float(printed) - value) <= 5e-4 * abs(value) + 1e-300, (printed, value)


def test_summary_one_convention_and_quiet_stderr(run):
    """stderr: exactly one ``note:`` line on Graphviz, the LMI solver's log lines as notes (each message
    once, none raw) and nothing else under ``--quiet``; stdout: every
    line labelled with the robot and mode, floats rounded to 4 significant digits, relative errors in
    percent (checked against metrics.json), the joint line in rad, then ``wrote DIR/``."""
    name, out, process = run
    label = COMBINATIONS[name][1]
    lines = [line for line in process.stderr.splitlines() if line.strip()]
    solver = [SOLVER_NOTE.match(line).group(1) for line in lines if SOLVER_NOTE.match(line)]
    assert len([line for line in lines if line.startswith("note: Graphviz")]) == 1, process.stderr
    assert len(lines) == 1 + len(solver) and len(solver) == len(set(solver)), process.stderr
    assert len(process.stderr.splitlines()) == len(lines) and "INFO:drake" not in process.stderr
    lines = process.stdout.splitlines()
    assert lines[-1] == f"wrote {out}/"
    metrics = json.loads((out / "metrics.json").read_text())
    section = "contact" if "contact" in metrics else "cartesian"
    checked_percent = 0
    for line in lines[:-1]:
        assert line.startswith(f"[{label}] "), line
        match = re.match(rf"\[{label}\] {section} (\w+): (.*)$", line)
        if match is None:
            continue
        entry = metrics[section][match.group(1)]
        for key, printed in ENTRY.findall(match.group(2)):
            value = entry[key]
            if "rel_error" in key:
                assert printed.endswith(" %"), (key, printed)
                _check_printed(printed[:-2], 100.0 * value)
                checked_percent += 1
            elif isinstance(value, float):
                _check_printed(printed, value)
    assert checked_percent >= 6                  # three relative errors per axis, at least two axes
    joint = [line for line in lines if line.startswith(f"[{label}] joint:")]
    assert len(joint) == 1, lines
    bound = metrics["joint"]["certified_bound"]
    if bound is None:
        assert joint[0].endswith("bound none"), joint
    else:
        _check_printed(re.search(r"bound (\S+) rad$", joint[0]).group(1), bound)
    for loop, value in metrics["joint"]["rms_error_after_5s"].items():   # None before 5 s: printed "none"
        printed = re.search(rf"\b{loop} (\S+?)[,;]", joint[0]).group(1)
        if value is None:
            assert printed == "none", joint
        else:
            _check_printed(printed, value)


def test_the_runner_refuses_what_has_no_side_before_simulating():
    """A robot x mode without a side, a part the mode lacks, an unknown mode: refused by name, nothing run."""
    from diagrams.wiring.scenario import build_scenario_diagram
    from diagrams.config import ScenarioConfig
    from diagrams.run.scenario import check_scenario
    from systems.robot import RobotConfig

    panda = ScenarioConfig(robot=RobotConfig(preset="panda"))
    check_scenario(panda, "contact")     # issue 17: a URDF arm in contact mode has its side now
    check_scenario(panda, "contact", transport="lcm")     # issue 18: and over LCM
    with pytest.raises(ValueError, match=r"^transport: 'lcm'"):
        check_scenario(ScenarioConfig(), "contact", transport="lcm")   # the two-link arm has no Panda boundary
    with pytest.raises(ValueError, match=r"^part: 'cartesian'"):
        check_scenario(ScenarioConfig(), "contact", "cartesian")
    with pytest.raises(ValueError, match=r"^mode must be one of \('paper', 'contact'\), got 'touch'"):
        check_scenario(ScenarioConfig(), "touch")
    with pytest.raises(ValueError, match=r"^robot: a 'panda' scenario needs its loaded RobotModel"):
        build_scenario_diagram(panda, None, None, ("pd",))
