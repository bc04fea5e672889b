"""The whole controller on any arm loaded by ``systems.robot``: n joints, 3 Cartesian axes.

The same cascade as ``diagrams.build.full`` (docs/theory.md §8), generalised: one learner per
translational axis (x, y, z; the Cartesian loop of ``diagrams.build.cartesian`` with three axes, each
with its own environment profile), the reference smoother, a differential-IK joint reference with
the end-effector orientation held (``systems.task_space``), and one true plant per controller
(bounded DOB, DOB off, PD + nominal gravity), each receiving fe at the end effector and an external
joint torque d(t). The DOB design is the sector LMI above 4 joints (one LMI; the vertex form needs
2^n) and the vertex LMI up to 4 (``robot.lmi_form`` overrides). Bounds, design, certified run and
the certificate's hypotheses come from the one calibration loop of ``diagrams.run.calibration`` (PD
and DOB runs of another episode), as for the two-link arm (docs/certificate.md).

``two_link`` keeps its own path (``diagrams.build.full``, closed-form IK): its results do not move.

Entry point: :func:`reproduce_robot` (files as ``scripts/reproduce_paper.py`` writes them).
"""
from __future__ import annotations

import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (Adder, ConstantVectorSource, LogVectorOutput, Sine, ZeroOrderHold)

from diagrams.build.cartesian import add_cartesian_loop, add_exosystem
from diagrams.config import ScenarioConfig, config_from_dict
from diagrams.build.full import CONTROLLERS, FullHandles, JointLoop, add_reference_source, wire_joint_loop
from diagrams.results.metrics import FullResult, joint_metrics
from diagrams.run.simulate import collect_cartesian, read_joint_loop, run_scenario_diagram
from diagrams.results.writers import write_cartesian_csv, write_joint_csv, write_metrics
from systems.dob import DobController, PdGravityController
from systems.lmi import default_disturbance_model, design_dob_gains
from systems.lmi_sector import design_dob_gains_sector
from systems.nominal_model import NominalModel, nominal_model_from_robot
from systems.robot import RobotModel, build_robot_plant, load_robot
from systems.sensors import ForceSensor
from systems.task_space import DifferentialIkReference, EndEffectorSpatialForce, PlantInteractionTorque
from diagrams.results.figures import fig3_impedance_gain, fig4_interaction_force, fig5_cost_to_go, fig6_joint_positions, fig7_joint_errors, gain_error_figure
from diagrams.results.visualization import EXTERNAL_SCRIPT, write_diagram_picture
from diagrams.run.calibration import CalibrationTarget, run_calibrated
from systems.robot import add_robot_to_builder

__all__ = ["robot_scenario", "pd_gains", "design_robot_controller", "build_robot_diagram", "run_robot_once",
           "robot_target", "run_robot", "reproduce_robot", "record_robot_animation"]

VERTEX_FORM_MAX_JOINTS = 4
# Cut-off of the reference smoother on a robot [Hz] (docs/decisions.md): the exploration dither
# through the 2 Hz smoother of the two-link arm asks the Panda's joints for ~1 rad/s^2 per sample;
# through the inertia error of the true arm that torque rate is the rate delta of the lumped
# disturbance, 0.55 N m per sample with the DOB at 2 Hz, 0.15 at 1 Hz.
ROBOT_REFERENCE_FILTER_HZ = 1.0


def robot_scenario(preset: str = "panda", duration: float = 130.0, seed: int = 0, overrides: dict | None = None
                   ) -> ScenarioConfig:
    """A 3-axis scenario for ``preset`` (set point 5 cm on every axis, the paper's eq. 69
    environment on each, reference smoother at ``ROBOT_REFERENCE_FILTER_HZ``), ``duration`` [s],
    exploration ``seed``; ``overrides`` nested as JSON."""
    data = {"duration": duration, "robot": {"preset": preset}, "exploration": {"seed": seed},
            "reference_filter_hz": ROBOT_REFERENCE_FILTER_HZ,
            "environment": {"x0": [0.0, 0.0, 0.0]}, "exosystem": {"sigma0": [[0.05], [0.05], [0.05]]}}
    config = config_from_dict(ScenarioConfig, data)
    return config_from_dict(ScenarioConfig, overrides, base=config) if overrides else config


def _per_joint(name: str, value, n: int) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.ndim == 0:
        return np.full(n, float(array))
    if array.shape != (n,):
        raise ValueError(f"{name} must be a scalar or have one entry per joint ({n}), got shape {array.shape}")
    return array.copy()


def pd_gains(robot: RobotModel, model: NominalModel, bandwidth_rad_s: float = 20.0, damping: float = 0.7
             ) -> tuple[np.ndarray, np.ndarray]:
    """PD baseline gains per joint: ``Kp = M_ii(q0) wn^2``, ``Kd = 2 zeta wn M_ii(q0)`` (or the
    config's), checked with the nominal ZOH model: the sampled loop ``Phi - Gamma [Kp Kd]`` must
    have spectral radius < 1 (docs/theory.md §6: PD gains that are not stable at 100 Hz are no baseline)."""
    n = robot.n
    cfg = robot.config
    diagonal = np.diag(robot.mass_matrix(robot.q0))
    Kp = _per_joint("robot.pd_Kp", cfg.pd_Kp, n) if cfg.pd_Kp is not None else diagonal * bandwidth_rad_s ** 2
    Kd = _per_joint("robot.pd_Kd", cfg.pd_Kd, n) if cfg.pd_Kd is not None else 2 * damping * bandwidth_rad_s * diagonal
    closed = model.Phi - model.Gamma @ np.hstack([np.diag(Kp), np.diag(Kd)])
    radius = float(np.max(np.abs(np.linalg.eigvals(closed))))
    if not radius < 1.0:
        raise ValueError(f"robot.pd_Kp, robot.pd_Kd: the PD loop sampled at T = {model.T:g} s is unstable on the "
                         f"nominal model (spectral radius {radius:.4f} >= 1)")
    return Kp, Kd


def design_robot_controller(config: ScenarioConfig, robot: RobotModel, model: NominalModel, wbar: float,
                            dbar: float):
    """Certified DOB design: vertex LMI for n <= 4 joints, sector LMI above (``robot.lmi_form``)."""
    Wf, Uf, K2, V2, K3 = default_disturbance_model(model.Gamma, config.dob.observer_pole)
    tau_max = robot.tau_limits if np.all(np.isfinite(robot.tau_limits)) else _per_joint(
        "dob.tau_max", config.dob.tau_max, robot.n)
    form = robot.config.lmi_form
    if form == "auto":
        form = "vertex" if robot.n <= VERTEX_FORM_MAX_JOINTS else "sector"
    if form == "vertex":
        return design_dob_gains(model.Phi, model.Gamma, Wf, Uf, K2, V2, tau_max=tau_max, wbar=wbar, dbar=dbar,
                                solver=config.dob.solver, K3=K3)
    return design_dob_gains_sector(model.Phi, model.Gamma, Wf, Uf, K2, V2, K3, tau_max, wbar, dbar,
                                   solver=config.dob.solver)


def _add_disturbance(builder: DiagramBuilder, robot: RobotModel):
    """d(t) = offset + amplitude sin(2 pi 0.2 t) [N m] per joint (Drake primitives)."""
    n = robot.n
    offset = _per_joint("robot.disturbance_offset", robot.config.disturbance_offset, n)
    amplitude = _per_joint("robot.disturbance_amplitude", robot.config.disturbance_amplitude, n)
    sine = builder.AddNamedSystem("disturbance_sine", Sine(amplitude, np.full(n, 2.0 * np.pi * 0.2), np.zeros(n)))
    constant = builder.AddNamedSystem("disturbance_offset", ConstantVectorSource(offset))
    total = builder.AddNamedSystem("disturbance_torque", Adder(2, n))
    builder.Connect(sine.get_output_port(0), total.get_input_port(0))
    builder.Connect(constant.get_output_port(), total.get_input_port(1))
    return total


def _add_robot_loop(builder, config, robot: RobotModel, name: str, controller, reference, measured_force,
                    held_force, disturbance) -> JointLoop:
    T, frame = config.T, robot.end_effector_frame
    plant = builder.AddNamedSystem(f"plant_{name}", build_robot_plant(robot.config, true_plant=True)[0])
    plant.SetDefaultPositions(robot.q0)
    controller = builder.AddNamedSystem(f"controller_{name}", controller)
    interaction = builder.AddNamedSystem(f"interaction_torque_{name}",
                                         PlantInteractionTorque(robot.nominal_plant, frame))
    tip_force = builder.AddNamedSystem(f"tip_force_{name}", EndEffectorSpatialForce(plant, frame))
    return wire_joint_loop(builder, T, name, plant, controller, interaction, tip_force, reference, measured_force,
                           held_force, disturbance)


def build_robot_diagram(config: ScenarioConfig, robot: RobotModel, design, model: NominalModel,
                        controllers: tuple = CONTROLLERS, include_lqr: bool = True):
    """Cartesian loop on 3 axes (+ LQR twin) -> smoother -> differential IK -> one true plant per
    controller. Returns ``(diagram, FullHandles)`` (the handles of ``diagrams.build.full``)."""
    if config.exosystem.n_axes != 3:
        raise ValueError(f"exosystem.sigma0: a robot scenario needs 3 axes (x, y, z), got {config.exosystem.n_axes}")
    builder = DiagramBuilder()
    exosystem, sigma_log = add_exosystem(builder, config)
    learned = add_cartesian_loop(builder, config, exosystem, "learned")
    lqr = add_cartesian_loop(builder, config, exosystem, "lqr") if include_lqr else None
    p_rest = robot.end_effector_pose(robot.q0).translation()
    reference = builder.AddNamedSystem("joint_reference", DifferentialIkReference(
        robot.nominal_plant, robot.end_effector_frame, robot.q0, p_rest + np.zeros(3), config.T))
    source = add_reference_source(builder, config, learned)
    builder.Connect(source.GetOutputPort("next_position"), reference.GetInputPort("next_position"))
    disturbance = _add_disturbance(builder, robot)
    held_force = builder.AddNamedSystem("held_interaction_force", ZeroOrderHold(config.T, 3))
    builder.Connect(learned.impedance.GetOutputPort("interaction_force"), held_force.get_input_port())
    measured_force = learned.impedance.GetOutputPort("interaction_force")
    if config.faults.sensor_active:
        sensor = builder.AddNamedSystem("force_sensor", ForceSensor(
            3, config.T, config.faults.force_noise_std, config.faults.force_dropout_probability, config.faults.seed))
        builder.Connect(measured_force, sensor.GetInputPort("force"))
        measured_force = sensor.GetOutputPort("measured_force")
    handles = FullHandles(exosystem, sigma_log, learned, lqr, reference,
                          LogVectorOutput(reference.GetOutputPort("reference"), builder, config.T),
                          nominal=model, design=design)
    for name in controllers:
        if name == "pd":
            Kp, Kd = pd_gains(robot, model)
            controller = PdGravityController(model.gravity_torque, config.T, Kp, Kd)
        else:
            controller = DobController.from_design(design, model, T=config.T, use_observer=(name == "dob"))
        handles.loops[name] = _add_robot_loop(builder, config, robot, name, controller, reference, measured_force,
                                              held_force, disturbance)
    diagram = builder.Build()
    diagram.set_name(f"impedance_learning_with_dob_{robot.config.preset}")
    return diagram, handles


def run_robot_once(config: ScenarioConfig, robot: RobotModel, design, model: NominalModel,
                   controllers: tuple = CONTROLLERS, include_lqr: bool = True, quiet: bool = True,
                   duration: float | None = None, label: str = "robot") -> FullResult:
    """Build the robot diagram with a given design and simulate it once (progress on stderr)."""
    duration = config.duration if duration is None else float(duration)
    diagram, handles = build_robot_diagram(config, robot, design, model, controllers, include_lqr)
    context, wall = run_scenario_diagram(diagram, config, duration, label, quiet)
    run_config = config if abs(duration - config.duration) < 1e-9 else dataclasses.replace(config, duration=duration)
    cartesian = collect_cartesian(run_config, handles, context, wall)
    n_samples = min(int(round(duration / config.T)) + 1, len(cartesian.t))
    loops = {name: read_joint_loop(loop, context, n_samples) for name, loop in handles.loops.items()}
    reference = handles.reference_log.FindLog(context).data().T[:n_samples]
    result = FullResult(config=run_config, cartesian=cartesian, reference=reference, loops=loops, design=design,
                        model=model, wall_s=wall)
    result.metrics = joint_metrics(result)
    return result


def robot_target(config: ScenarioConfig, robot: RobotModel, model: NominalModel):
    """The :class:`diagrams.run.calibration.CalibrationTarget` of ``robot``: episodes through
    :func:`run_robot_once`, designs through :func:`design_robot_controller` (the sector design has
    no unmatched input: hypothesis (b) is checked on the run, docs/certificate.md)."""
    def run_once(episode, design, controllers, include_lqr, quiet, duration=None, label="robot"):
        return run_robot_once(episode, robot, design, model, CONTROLLERS if controllers is None else tuple(controllers),
                              include_lqr, quiet, duration=duration, label=label)

    def design(wbar: float, dbar: float, ebar: float):
        return design_robot_controller(config, robot, model, wbar, dbar)

    return CalibrationTarget(model, run_once, design, unmatched_input=False)


def run_robot(config: ScenarioConfig, quiet: bool = True, max_redesigns: int = 2, robot: RobotModel | None = None
              ) -> tuple[FullResult, RobotModel]:
    """The calibration loop of ``diagrams.run.calibration`` (bounds from another episode, design, the
    certified run of the three controllers, hypotheses (a)-(d) checked on it) on ``config.robot``
    (loaded unless ``robot`` is given)."""
    robot = load_robot(config.robot) if robot is None else robot
    model = nominal_model_from_robot(robot, config.T)
    result = run_calibrated(config, robot_target(config, robot, model), quiet=quiet, max_redesigns=max_redesigns,
                            label=f"{robot.config.preset} (certified run)")
    return result, robot


def _lmi_section(design) -> dict:
    """The ``"lmi"`` section of metrics.json, from the design's own numpy re-check."""
    certificate = design.verify()
    section = {"status": "certified", "certificate": getattr(design, "certificate_form", "vertex"),
               "lam": float(design.lam), "bound": float(design.bound), "solve_time_s": float(design.solve_time_s),
               "n_solves": int(design.n_solves), "wbar": float(design.wbar), "dbar": float(design.dbar),
               "tau_max": [float(v) for v in design.tau_max],
               "observer_spectral_radius": float(certificate.observer_spectral_radius),
               "linear_region_margins_Nm": [float(v) for v in certificate.linear_region_margins]}
    if section["certificate"] == "sector":
        section.update(lmi_min_eigenvalue=float(certificate.lmi_min_eigenvalue),
                       budget_margin=float(certificate.budget_margin),
                       closed_loop_spectral_radius=float(certificate.closed_loop_spectral_radius))
    else:
        section.update(n_vertices=int(certificate.n_vertices),
                       max_vertex_spectral_radius=float(certificate.max_vertex_spectral_radius),
                       max_lmi_eigenvalue=float(certificate.max_lmi_eigenvalue))
    return section


def _saturation_after(result: FullResult, seconds: float = 1.0) -> dict:
    start = int(round(seconds / result.config.T))
    return {name: float(np.mean(np.any(log.saturation[start:] > 0.5, axis=1))) if len(log.saturation) > start
            else None for name, log in result.loops.items()}


def reproduce_robot(config: ScenarioConfig, out_dir, quiet: bool = False, meshcat: bool = False) -> dict:
    """Run the whole controller on ``config.robot`` and write, in ``out_dir``: fig3-5 and gain_error
    (3 axes), fig6/fig7 (n joints), cartesian.csv (``_x, _y, _z`` columns), joint.csv (``q1..qn``,
    ``qr1..``, ``e1..``, ``tau1..``, ``e*_nodob``, ``e*_pd``), dob_design.json (with ``"certificate"``)
    and metrics.json (the keys of the two-link run, plus ``robot``). Returns the metrics sections."""
    if config.robot.preset == "two_link":
        raise ValueError("robot.preset: 'two_link' runs through diagrams.build.full (scripts/reproduce_paper.py default); "
                         "reproduce_robot takes 'panda' or 'file'")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    full, robot = run_robot(config, quiet=quiet)
    result = full.cartesian
    fig3_impedance_gain(result, out / "fig3_impedance_gain.png")
    fig4_interaction_force(result, out / "fig4_interaction_force.png")
    fig5_cost_to_go(result, out / "fig5_cost_to_go.png")
    gain_error_figure(result, out / "gain_error.png")
    fig6_joint_positions(full, out / "fig6_joint_positions.png")
    fig7_joint_errors(full, out / "fig7_joint_errors.png")
    write_cartesian_csv(result, out / "cartesian.csv")
    write_joint_csv(full, out / "joint.csv")
    with open(out / "dob_design.json", "w", encoding="utf-8") as handle:
        json.dump(full.design.to_json_dict(), handle, indent=2)
    Kp, Kd = pd_gains(robot, full.model)
    diagram = build_robot_diagram(config, robot, full.design, full.model)[0]   # the diagram that ran
    controller_only = build_robot_diagram(config, robot, full.design, full.model, ("dob",), include_lqr=False)[0]
    write_diagram_picture(controller_only, out, "diagram_controller")
    pictures = write_diagram_picture(diagram, out, "diagram")
    sections = {"cartesian": result.metrics,
                "joint": {**full.metrics, "calibration": full.calibration,
                          "saturation_fraction_after_1s": _saturation_after(full)},
                "lmi": {**_lmi_section(full.design), "applies_to_run": bool(full.metrics.get("certified", False))},
                "robot": {"preset": config.robot.preset, "n_joints": robot.n, "joint_names": list(robot.joint_names),
                          "end_effector_frame": robot.end_effector_frame, "q0": robot.q0.tolist(),
                          "tau_limits_Nm": robot.tau_limits.tolist(), "pd_Kp": Kp.tolist(), "pd_Kd": Kd.tolist()},
                "timing": {"full_wall_s": full.wall_s},
                "diagram_picture": {kind: path.name for kind, path in pictures.items()}}
    write_metrics(out / "metrics.json", config, sections)
    if not quiet:
        for axis, entry in result.metrics.items():
            print(f"{axis}: gain error median {entry.get('gain_rel_error_median', math.nan):.4g}, "
                  f"max {entry.get('gain_rel_error_max', math.nan):.4g}", file=sys.stderr)
        joint = sections["joint"]
        print(f"joint: rms after 5 s {joint['rms_error_after_5s']}, certified bound {joint['certified_bound']}",
              file=sys.stderr)
    if meshcat:
        record_robot_animation(full, robot, out / "animation.html")
    return sections


def record_robot_animation(full: FullResult, robot: RobotModel, out_path, fps: float = 15.0, speed: float = 4.0,
                           loop: str = "dob") -> Path:
    """Replay the run of ``loop`` in a localhost Meshcat (the true robot with its visual meshes, no
    collision geometry; a green sphere at the Cartesian reference p_rest + x(k)) and write the
    self-contained ``StaticHtml`` to ``out_path``; ``speed`` x real time."""
    from pydrake.geometry import Meshcat, MeshcatParams, MeshcatVisualizer, MeshcatVisualizerParams, Rgba, Sphere
    from pydrake.math import RigidTransform

    q = np.asarray(full.loops[loop].q, dtype=float)
    x = np.asarray(full.cartesian.learned.position, dtype=float)
    p_rest = robot.end_effector_pose(robot.q0).translation()
    meshcat = Meshcat(MeshcatParams(host="localhost", port=None))
    builder = DiagramBuilder()
    plant, scene_graph = add_robot_to_builder(builder, robot.config, true_plant=True)
    visualizer = MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat,
                                                MeshcatVisualizerParams(publish_period=1.0 / fps, prefix="robot"))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    meshcat.SetObject("/reference", Sphere(0.015), Rgba(0.1, 0.8, 0.2, 0.7))
    meshcat.SetCameraPose(p_rest + np.array([1.0, -1.0, 0.3]), 0.5 * p_rest)
    T, n = float(full.config.T), min(len(q), len(x))
    visualizer.StartRecording(set_transforms_while_recording=True)
    for j in range(int((n - 1) * T / speed * fps) + 1):
        t = j / fps
        k = min(int(round(t * speed / T)), n - 1)
        context.SetTime(t)
        plant.SetPositions(plant_context, q[k])
        visualizer.ForcedPublish(visualizer.GetMyContextFromRoot(context))
        meshcat.SetTransform("/reference", RigidTransform(p_rest + x[k]), t)
    visualizer.StopRecording()
    visualizer.PublishRecording()
    html = meshcat.StaticHtml()
    if EXTERNAL_SCRIPT.search(html):
        raise RuntimeError("meshcat.StaticHtml() references an external script; the animation would need the network")
    out_path = Path(out_path)
    out_path.write_text(html, encoding="utf-8")
    return out_path
