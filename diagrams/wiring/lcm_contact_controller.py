"""Contact mode's controller as an LCM client of a Panda (docs/hardware.md "Contact mode over LCM").

The status's ``joint_torque_external`` -> Drake's sign convention (``systems.robot_conventions``: the
Panda's is negated in the LCM messages; ``hardware.external_torque_sign`` overrides) ->
``systems.panda_lcm.ExternalTorqueForce`` (fm = pinv(J_hat(q)^T) tau_ext, the mapping of
``systems.force_estimate``) -> the contact learner (``PositionLearner`` on the learned axes, x(k) by
the nominal model's FK) -> IK -> the joint controller (J_hat^T fm fed forward) -> ``CommandSafety`` ->
``PANDA_COMMAND``: the controller half of ``diagrams.wiring.robot_contact``'s learned loop, the same
blocks with the same parameters. ``systems.force_sign_check.ForceSignCheck`` watches the first
``hardware.force_sign_check_s``: a force that does not oppose the penetration stops the run
(``ForceSignError``) through ``CommandSafety``'s stop request, before the learner's warm-up ends.
The status path, the joint side and the publishers are ``diagrams.wiring.lcm_controller``'s.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.lcm import DrakeLcm
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Gain, LogVectorOutput, MatrixGain, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from diagrams.wiring.contact import add_contact_reference, add_feedforward_force
from diagrams.wiring.lcm_controller import (LcmControllerHandles, add_command_publisher, add_joint_side,
                                            add_status_path, add_stop_requests)
from diagrams.wiring.robot_contact import axis_exosystem
from diagrams.wiring.station import contact_rest_point
from diagrams.config import ScenarioConfig
from systems.contact_medium import ContactMedium, axis_indices
from systems.exosystem import ReferenceExosystem
from systems.force_sign_check import ForceSignCheck
from systems.nominal_model import NominalModel
from systems.panda_lcm import ExternalTorqueForce
from systems.position_learner import FixedPositionPolicy, OraclePositionPolicy, PositionLearner, learned_position_policy
from systems.robot import RobotModel
from systems.robot_conventions import conventions_for
from systems.task_space import DifferentialIkReference, PlantInteractionTorque


def reading_conventions(config: ScenarioConfig):
    """The signs the controller reads the status with: the Panda's row (the messages are
    drake-franka-driver's), ``hardware.external_torque_sign`` overriding its external-torque sign."""
    return conventions_for("panda", config.hardware.external_torque_sign)


@dataclass
class ControllerContact:
    """Contact mode's blocks in the controller and their loggers (period T): sigma(k), the policy's
    xr(k), xr(k+1), K(k), e(k), the force read from the status fm(k) (learned axes), q_bar_r(k), fm(k)
    in world (3); ``sign_check`` the start-up check of the force's sign."""

    axes: tuple
    frame: str
    p_rest: np.ndarray
    policy: PositionLearner | FixedPositionPolicy | OraclePositionPolicy
    force: ExternalTorqueForce
    sign_check: ForceSignCheck
    sigma_log: object
    reference_log: object
    next_reference_log: object
    gain_log: object
    exploration_log: object
    measured_force_log: object
    joint_reference_log: object
    world_force_log: object


def _exploration_source(builder: DiagramBuilder, exploration):
    """A ``TrajectorySource`` playing ``exploration`` = (sample times (N,) [s], e(k) (N, n_a)): a zero-order
    hold whose value at every t_k (the last included) is e(k)."""
    t, values = (np.asarray(a, dtype=float) for a in exploration)
    breaks = np.append(t, t[-1] + (t[-1] - t[-2] if len(t) > 1 else 1.0))
    source = builder.AddNamedSystem("learned_exploration", TrajectorySource(
        PiecewisePolynomial.ZeroOrderHold(breaks, np.vstack([values, values[-1:]]).T)))
    return source.get_output_port()


def _add_policy(builder: DiagramBuilder, config: ScenarioConfig, n_axes: int, exo_config, measurement, force,
                exploration):
    """The learned loop's policy of ``learner.method`` (``PositionLearner``, fm from the status; "fixed": a
    ``FixedPositionPolicy``), or with ``exploration`` the oracle twin's ``OraclePositionPolicy`` ((Ce, Ke) of
    the medium's profile, the learner's e(k) replayed)."""
    contact, learner, T = config.contact, config.learner, config.T
    if exploration is None:
        policy = builder.AddNamedSystem("policy_learned", learned_position_policy(exo_config, contact, T, learner,
                                                                                  np.zeros(n_axes)))
    else:
        policy = builder.AddNamedSystem("policy_oracle", OraclePositionPolicy(
            exo_config, contact, T, learner.gamma, learner.S, learner.R, np.zeros(n_axes)))
    if exploration is None:
        builder.Connect(force.GetOutputPort("axis_force"), policy.GetInputPort("measured_force"))
    else:
        builder.Connect(measurement.GetOutputPort("parameters"), policy.GetInputPort("parameters"))
        builder.Connect(_exploration_source(builder, exploration), policy.GetInputPort("exploration"))
    return policy


def _add_contact_policy(builder: DiagramBuilder, config: ScenarioConfig, robot: RobotModel, state, external,
                        exploration=None):
    """Exosystem, x(k) by nominal FK, fm = pinv(J^T) tau_ext, the policy (:func:`_add_policy`), the
    selection of the learned axes and the IK: the controller half of ``diagrams.wiring.robot_contact``'s
    learned loop (or of its oracle twin). Returns (``ControllerContact``, IK block, fm world port (3))."""
    contact, T = config.contact, config.T
    frame = contact.frame or robot.end_effector_frame
    axes, index = contact.axes, axis_indices(contact.axes)
    p_rest = contact_rest_point(robot, frame)
    exo_config = axis_exosystem(config, index)
    exosystem = builder.AddNamedSystem("exosystem", ReferenceExosystem(exo_config, T))
    measurement = builder.AddNamedSystem("tip_measurement", ContactMedium(
        robot.nominal_plant, frame, p_rest, config.environment.profile(), T, axes))
    force = builder.AddNamedSystem("external_force", ExternalTorqueForce(robot.nominal_plant, frame, axes))
    policy = _add_policy(builder, config, len(axes), exo_config, measurement, force, exploration)
    selection = builder.AddNamedSystem("reference_world", MatrixGain(np.eye(3)[:, index]))
    reference = builder.AddNamedSystem("joint_reference", DifferentialIkReference(
        robot.nominal_plant, frame, robot.q0, p_rest, T))
    sign_check = builder.AddNamedSystem("force_sign_check", ForceSignCheck(
        len(axes), T, config.hardware.force_sign_check_s, config.hardware.force_sign_min_travel_m, axes))
    for system in (measurement, force):
        builder.Connect(state, system.GetInputPort("state"))
    builder.Connect(external, force.GetInputPort("joint_torque_external"))
    builder.Connect(measurement.GetOutputPort("penetration"), sign_check.GetInputPort("penetration"))
    builder.Connect(force.GetOutputPort("axis_force"), sign_check.GetInputPort("force"))
    builder.Connect(measurement.GetOutputPort("penetration"), policy.GetInputPort("position"))
    builder.Connect(exosystem.GetOutputPort("sigma"), policy.GetInputPort("sigma"))
    _, next_reference = add_contact_reference(builder, contact, T, policy, np.zeros(len(axes)))
    builder.Connect(next_reference, selection.get_input_port())
    builder.Connect(selection.get_output_port(), reference.GetInputPort("next_position"))

    def log(port):
        return LogVectorOutput(port, builder, T)

    handles = ControllerContact(axes, frame, p_rest, policy, force, sign_check, log(exosystem.GetOutputPort("sigma")),
                                *(log(policy.GetOutputPort(port)) for port in
                                  ("reference", "next_reference", "gain", "exploration")),
                                log(force.GetOutputPort("axis_force")), log(reference.GetOutputPort("reference")),
                                log(force.GetOutputPort("measured_force")))
    return handles, reference, add_feedforward_force(builder, contact, T, force.GetOutputPort("measured_force"), 3)


def build_lcm_contact_controller(config: ScenarioConfig, robot: RobotModel, design, model: NominalModel, name: str,
                                 lcm, pd_gains=None, safety_limits=None, exploration=None,
                                 status_lcm=None) -> LcmControllerHandles:
    """Contact mode's controller diagram of joint controller ``name`` (``dob``, ``no_dob``, ``pd``) on
    ``lcm`` (module docstring); statuses from ``status_lcm`` (default: a ``memq://`` bus of its own, fed by
    the runner's ``StatusGate``). No tip-force channel (the medium is on the station). ``exploration`` =
    (sample times (N,) [s], e(k) (N, n_a)) of a learned episode: the oracle twin's controller instead
    (``OraclePositionPolicy`` with that exploration; its own robot, i.e. its own station and episode).
    ``safety_limits``: ``CommandSafety``'s (effort (n) [N m], rate [N m/s]), default the robot's.
    The handles' ``cartesian`` is None, ``contact`` the policy side."""
    status_lcm = DrakeLcm("memq://") if status_lcm is None else status_lcm
    builder = DiagramBuilder()
    state, status, receiver = add_status_path(builder, status_lcm, robot.n)
    sign = builder.AddNamedSystem("external_torque_to_drake", Gain(
        float(reading_conventions(config).external_torque_sign), robot.n))
    builder.Connect(receiver.GetOutputPort("torque_external"), sign.get_input_port())
    contact, reference, force = _add_contact_policy(builder, config, robot, state, sign.get_output_port(),
                                                    exploration)
    interaction = builder.AddNamedSystem("interaction_torque", PlantInteractionTorque(robot.nominal_plant,
                                                                                      contact.frame))
    builder.Connect(state, interaction.GetInputPort("state"))
    builder.Connect(force, interaction.GetInputPort("interaction_force"))
    controller, safety, logs = add_joint_side(builder, config, robot, design, model, name, pd_gains, state, status,
                                              reference, interaction, safety_limits)
    add_stop_requests(builder, safety, (contact.sign_check.GetOutputPort("stop_request"),))
    publishers = (add_command_publisher(builder, lcm, robot.n, safety.GetOutputPort("command")),)
    diagram = builder.Build()
    diagram.set_name(f"lcm_contact_controller_{name}")
    return LcmControllerHandles(diagram, None, controller, safety, publishers, *logs, contact=contact, lcm=lcm,
                                status_lcm=status_lcm)
