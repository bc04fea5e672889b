"""The diagram of the whole controller on an arm loaded by ``systems.robot``: n joints, 3 Cartesian axes.

The cascade of ``diagrams.build.full`` generalised (docs/theory.md §8): one learner per translational
axis (x, y, z; the Cartesian loop of ``diagrams.build.cartesian`` with three axes, each with its own
environment profile), the reference smoother, a differential-IK joint reference with the end-effector
orientation held (``systems.task_space``), and one true plant per controller (bounded DOB, DOB off,
PD + nominal gravity), each receiving fe at the end effector and an external joint torque d(t). The
joint loops are wired by :func:`diagrams.build.full.wire_joint_loop`, as on the two-link arm.
"""
from __future__ import annotations

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, ConstantVectorSource, LogVectorOutput, Sine, ZeroOrderHold

from diagrams.build.cartesian import add_cartesian_loop, add_exosystem
from diagrams.build.full import CONTROLLERS, FullHandles, JointLoop, add_reference_source, wire_joint_loop
from diagrams.config import ScenarioConfig
from systems.dob import DobController, PdGravityController
from systems.nominal_model import NominalModel
from systems.robot import RobotModel, build_robot_plant
from systems.sensors import ForceSensor
from systems.task_space import DifferentialIkReference, EndEffectorSpatialForce, PlantInteractionTorque

__all__ = ["per_joint", "pd_gains", "add_robot_disturbance", "add_robot_cartesian_side", "add_measured_force",
           "build_robot_diagram"]


def per_joint(name: str, value, n: int) -> np.ndarray:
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
    Kp = per_joint("robot.pd_Kp", cfg.pd_Kp, n) if cfg.pd_Kp is not None else diagonal * bandwidth_rad_s ** 2
    Kd = per_joint("robot.pd_Kd", cfg.pd_Kd, n) if cfg.pd_Kd is not None else 2 * damping * bandwidth_rad_s * diagonal
    closed = model.Phi - model.Gamma @ np.hstack([np.diag(Kp), np.diag(Kd)])
    radius = float(np.max(np.abs(np.linalg.eigvals(closed))))
    if not radius < 1.0:
        raise ValueError(f"robot.pd_Kp, robot.pd_Kd: the PD loop sampled at T = {model.T:g} s is unstable on the "
                         f"nominal model (spectral radius {radius:.4f} >= 1)")
    return Kp, Kd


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
    URDF arm, with their loggers: the ``FullHandles`` of ``diagrams.build.full`` (no joint loop yet)."""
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


def build_robot_diagram(config: ScenarioConfig, robot: RobotModel, design, model: NominalModel,
                        controllers: tuple = CONTROLLERS, include_lqr: bool = True):
    """Cartesian loop on 3 axes (+ LQR twin) -> smoother -> differential IK -> one true plant per
    controller. Returns ``(diagram, FullHandles)`` (the handles of ``diagrams.build.full``)."""
    if config.exosystem.n_axes != 3:
        raise ValueError(f"exosystem.sigma0: a robot scenario needs 3 axes (x, y, z), got {config.exosystem.n_axes}")
    builder = DiagramBuilder()
    handles = add_robot_cartesian_side(builder, config, robot, model, design, include_lqr)
    learned, reference = handles.learned, handles.reference
    disturbance = add_robot_disturbance(builder, robot)
    held_force = builder.AddNamedSystem("held_interaction_force", ZeroOrderHold(config.T, 3))
    builder.Connect(learned.impedance.GetOutputPort("interaction_force"), held_force.get_input_port())
    measured_force = add_measured_force(builder, config, learned)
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
