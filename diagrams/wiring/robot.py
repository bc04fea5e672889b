"""The diagram of the whole controller on an arm loaded by ``systems.robot``: n joints, 3 Cartesian axes.

The cascade of ``diagrams.wiring.full`` generalised (docs/theory.md §8): one learner per translational
axis (x, y, z; the Cartesian loop of ``diagrams.wiring.cartesian`` with three axes, each with its own
environment profile), the reference smoother, a differential-IK joint reference with the end-effector
orientation held (``systems.task_space``), and one true plant per controller (bounded DOB, DOB off,
PD + nominal gravity), each receiving fe at the end effector and an external joint torque d(t). The
joint loops are wired by :func:`diagrams.wiring.full.wire_joint_loop`, as on the two-link arm.
"""
from __future__ import annotations

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, ConstantVectorSource, LogVectorOutput, Sine, ZeroOrderHold

from diagrams.wiring.cartesian import add_cartesian_loop, add_exosystem
from diagrams.wiring.full import (CONTROLLERS, FullHandles, JointLoop, add_force_paths, add_reference_source,
                                 check_controllers, wire_joint_loop)
from diagrams.config import ScenarioConfig
from systems.arm import UnreachableError
from systems.dob import DobController, PdGravityController
from systems.nominal_model import NominalModel
from systems.notes import note
from systems.pd_gains import PdGains, default_pd_gains, given_pd_gains
from systems.robot import RobotModel, build_robot_plant
from systems.sampling import GuardedHold
from systems.sensors import ForceSensor
from systems.task_space import DifferentialIkReference, EndEffectorSpatialForce, PlantInteractionTorque

__all__ = ["per_joint", "pd_gains", "robot_pd_gains", "design_tau_max", "add_robot_disturbance", "add_robot_cartesian_side", "add_measured_force",
           "build_robot_diagram", "build_robot_recorder", "build_robot_replay_diagram"]


def per_joint(name: str, value, n: int) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.ndim == 0:
        return np.full(n, float(array))
    if array.shape != (n,):
        raise ValueError(f"{name} must be a scalar or have one entry per joint ({n}), got shape {array.shape}")
    return array.copy()


def robot_pd_gains(robot: RobotModel, model: NominalModel) -> PdGains:
    """The PD baseline's gains and how they were chosen: the config's ``robot.pd_Kp`` / ``pd_Kd``
    (checked stable when sampled on the nominal ZOH model), else the rule of ``systems.pd_gains``
    (``Kp = M_ii(q0) wn^2``, ``Kd = 2 zeta wn M_ii(q0)``, ``wn`` lowered from 20 rad/s until the sampled
    loop is stable with a gain margin; a ``note:`` line when it was lowered)."""
    n, cfg = robot.n, robot.config
    diagonal = np.diag(robot.mass_matrix(robot.q0))
    if cfg.pd_Kp is None and cfg.pd_Kd is None:
        gains = default_pd_gains(diagonal, model.Phi, model.Gamma)
        if gains.note is not None:
            note(gains.note)
        return gains
    rule = default_pd_gains(diagonal, model.Phi, model.Gamma) if cfg.pd_Kp is None or cfg.pd_Kd is None else None
    Kp = per_joint("robot.pd_Kp", cfg.pd_Kp, n) if cfg.pd_Kp is not None else rule.Kp
    Kd = per_joint("robot.pd_Kd", cfg.pd_Kd, n) if cfg.pd_Kd is not None else rule.Kd
    return given_pd_gains(Kp, Kd, model.Phi, model.Gamma)


def pd_gains(robot: RobotModel, model: NominalModel) -> tuple[np.ndarray, np.ndarray]:
    """``(Kp, Kd)`` (n,) of :func:`robot_pd_gains` (docs/theory.md §6: PD gains that are not stable at
    100 Hz are no baseline)."""
    gains = robot_pd_gains(robot, model)
    return gains.Kp, gains.Kd


def design_tau_max(config: ScenarioConfig, robot: RobotModel) -> np.ndarray:
    """The design's per-joint saturation [N m]: the robot's limits (``robot.tau_max`` or the file's
    ``<limit effort>``), ``dob.tau_max`` for a joint without one (``robot.tau_limits_source`` says which)."""
    fallback = per_joint("dob.tau_max", config.dob.tau_max, robot.n)
    missing = [name for name, limit in zip(robot.joint_names, robot.tau_limits) if not np.isfinite(limit)]
    if missing and robot.config.preset != "two_link":
        note(f"robot: no effort limit for {', '.join(missing)} in the model: the DOB design takes dob.tau_max "
             f"({', '.join(f'{v:g}' for v in fallback[~np.isfinite(robot.tau_limits)])} N m) there")
    return np.where(np.isfinite(robot.tau_limits), robot.tau_limits, fallback)


def add_robot_disturbance(builder: DiagramBuilder, robot: RobotModel):
    """d(t) = offset + amplitude sin(2 pi 0.2 t) [N m] per joint (Drake primitives)."""
    n = robot.n
    offset = per_joint("robot.disturbance_offset", robot.config.disturbance_offset, n)
    amplitude = per_joint("robot.disturbance_amplitude", robot.config.disturbance_amplitude, n)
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


def add_robot_cartesian_side(builder: DiagramBuilder, config: ScenarioConfig, robot: RobotModel, model, design,
                             include_lqr: bool):
    """The Cartesian loop on 3 axes (+ LQR twin), the reference smoother and the differential IK of a
    URDF arm, with their loggers: the ``FullHandles`` of ``diagrams.wiring.full`` (no joint loop yet)."""
    exosystem, sigma_log = add_exosystem(builder, config)
    learned = add_cartesian_loop(builder, config, exosystem, "learned")
    lqr = add_cartesian_loop(builder, config, exosystem, "lqr") if include_lqr else None
    p_rest = robot.end_effector_pose(robot.q0).translation()
    reference = builder.AddNamedSystem("joint_reference", DifferentialIkReference(
        robot.nominal_plant, robot.end_effector_frame, robot.q0, p_rest + np.zeros(3), config.T))
    source = add_reference_source(builder, config, learned)
    builder.Connect(source.GetOutputPort("next_position"), reference.GetInputPort("next_position"))
    return FullHandles(exosystem, sigma_log, learned, lqr, reference,
                       LogVectorOutput(reference.GetOutputPort("reference"), builder, config.T),
                       nominal=model, design=design)


def add_measured_force(builder: DiagramBuilder, config: ScenarioConfig, learned):
    """fe(k) as the controller measures it: the learned loop's force, through the seeded
    ``ForceSensor`` when ``faults`` asks for noise or dropouts. Returns the output port."""
    measured = learned.impedance.GetOutputPort("interaction_force")
    if config.faults.sensor_active:
        sensor = builder.AddNamedSystem("force_sensor", ForceSensor(
            3, config.T, config.faults.force_noise_std, config.faults.force_dropout_probability, config.faults.seed))
        builder.Connect(measured, sensor.GetInputPort("force"))
        measured = sensor.GetOutputPort("measured_force")
    return measured


def _robot_controller(config: ScenarioConfig, robot: RobotModel, design, model: NominalModel, name: str):
    """The controller block of loop ``name``: PD + nominal gravity, or the DOB law (with or without observer)."""
    if name == "pd":
        Kp, Kd = pd_gains(robot, model)
        return PdGravityController(model.gravity_torque, config.T, Kp, Kd)
    return DobController.from_design(design, model, T=config.T, use_observer=(name == "dob"))


def _add_robot_loops(builder, config, robot: RobotModel, design, model: NominalModel, controllers, reference,
                     measured_force, held_force) -> dict:
    """One controller + its own true plant per name in ``controllers`` (reading ``reference``'s
    ``reference`` / ``next_reference`` outputs), with d(t) on every plant. Returns the loops by name."""
    disturbance = add_robot_disturbance(builder, robot)
    loops = {}
    for name in controllers:
        controller = _robot_controller(config, robot, design, model, name)
        loops[name] = _add_robot_loop(builder, config, robot, name, controller, reference, measured_force,
                                      held_force, disturbance)
    return loops


def _check_axes(config: ScenarioConfig) -> None:
    if config.exosystem.n_axes != 3:
        raise ValueError(f"exosystem.sigma0: a robot scenario needs 3 axes (x, y, z), got {config.exosystem.n_axes}")


def build_robot_diagram(config: ScenarioConfig, robot: RobotModel, design, model: NominalModel,
                        controllers: tuple = CONTROLLERS, include_lqr: bool = True):
    """Cartesian loop on 3 axes (+ LQR twin) -> smoother -> differential IK -> one true plant per
    controller. Returns ``(diagram, FullHandles)`` (the handles of ``diagrams.wiring.full``)."""
    _check_axes(config)
    builder = DiagramBuilder()
    handles = add_robot_cartesian_side(builder, config, robot, model, design, include_lqr)
    learned, reference = handles.learned, handles.reference
    held_force = builder.AddNamedSystem("held_interaction_force", ZeroOrderHold(config.T, 3))
    builder.Connect(learned.impedance.GetOutputPort("interaction_force"), held_force.get_input_port())
    measured_force = add_measured_force(builder, config, learned)
    handles.loops.update(_add_robot_loops(builder, config, robot, design, model, controllers, reference,
                                          measured_force, held_force))
    diagram = builder.Build()
    diagram.set_name(f"impedance_learning_with_dob_{robot.config.preset}")
    return diagram, handles


def build_robot_recorder(config: ScenarioConfig, robot: RobotModel, include_lqr: bool = False):
    """The Cartesian side of :func:`build_robot_diagram` alone (learned loop + LQR twin when
    ``include_lqr``, smoother, differential IK; no joint loop), with the loggers a recording needs
    (``diagrams.run.replay.recording_from_context``): q_bar_r(k), fe(k) and q_bar_r(k+1) sampled at
    kT by a :class:`GuardedHold` (where the DOB controllers read it; an unreachable target is kept
    with its time, not raised). Returns ``(diagram, FullHandles)``."""
    _check_axes(config)
    builder = DiagramBuilder()
    handles = add_robot_cartesian_side(builder, config, robot, None, None, include_lqr)
    following = handles.reference.GetOutputPort("next_reference")
    hold = builder.AddNamedSystem("next_reference_sample", GuardedHold(following.size(), config.T, (UnreachableError,)))
    builder.Connect(following, hold.get_input_port())
    handles.next_reference_sample = hold
    handles.next_reference_log = LogVectorOutput(hold.get_output_port(), builder, config.T)
    diagram = builder.Build()
    diagram.set_name(f"cartesian_side_{robot.config.preset}")
    return diagram, handles


def build_robot_replay_diagram(config: ScenarioConfig, robot: RobotModel, design, model: NominalModel, source,
                               controllers: tuple = CONTROLLERS):
    """The joint loops of :func:`build_robot_diagram` (same force paths, same loops, same wiring)
    driven by ``source``, a Drake system with outputs ``reference``, ``next_reference`` and
    ``interaction_force`` (``diagrams.run.replay.replay_source`` of a recording). Returns
    ``(diagram, loops by name)``."""
    check_controllers(controllers)
    builder = DiagramBuilder()
    source = builder.AddSystem(source)
    held_force, measured_force = add_force_paths(builder, config, source.GetOutputPort("interaction_force"))
    loops = _add_robot_loops(builder, config, robot, design, model, controllers, source, measured_force, held_force)
    diagram = builder.Build()
    diagram.set_name(f"joint_loops_on_a_recording_{robot.config.preset}")
    return diagram, loops
