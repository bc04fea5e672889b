"""The controller as an LCM client of a Panda: status in, torque commands out, nothing else shared.

``PANDA_STATUS`` -> ``PandaStatusReceiver`` -> [q; v] -> the blocks of the single robot diagram
(``diagrams.run.robot_run.build_robot_diagram``: exosystem, learned Cartesian loop (+ LQR twin),
reference smoother, ``DifferentialIkReference``, ``PlantInteractionTorque`` on the nominal model, one
joint controller: DOB, DOB off or PD + nominal gravity) -> ``systems.panda_safety.CommandSafety``
(finite, effort and rate limits, stale or non-finite status -> zero and stop) ->
``TorqueCommandEncoder`` -> ``PANDA_COMMAND`` (torque mode, stamped with context time + clock
offset). The held fe(k) of the virtual environment goes to ``PANDA_SIM_TIP_FORCE`` (paper mode).
Both publishers publish only when the runner says (``LcmControllerHandles.publish``), after the
sample's updates: the command of sample k leaves with tau(k).

Contact mode (:func:`build_lcm_contact_controller`): the status's ``joint_torque_external`` ->
``systems.panda_lcm.ExternalTorqueForce`` (fm = pinv(J_hat(q)^T) tau_ext, the mapping of
``systems.force_estimate``) -> the contact learner (``PositionLearner`` on the learned axes, x(k) by
the nominal model's FK) -> IK -> the joint controller (J_hat^T fm fed forward) -> ``CommandSafety`` ->
``PANDA_COMMAND``: the controller half of ``diagrams.wiring.robot_contact``'s learned loop, the same
blocks with the same parameters.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from drake import lcmt_panda_status
from pydrake.manipulation import PandaStatusReceiver
from pydrake.systems.framework import DiagramBuilder, TriggerType
from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem
from pydrake.systems.primitives import LogVectorOutput, MatrixGain, Multiplexer, TrajectorySource, ZeroOrderHold
from pydrake.trajectories import PiecewisePolynomial

from diagrams.wiring.full import FullHandles
from diagrams.wiring.robot import add_measured_force, add_robot_cartesian_side
from diagrams.wiring.contact import add_contact_reference, add_feedforward_force
from diagrams.wiring.robot_contact import axis_exosystem
from diagrams.wiring.station import contact_rest_point
from diagrams.config import ScenarioConfig
from systems.contact_medium import ContactMedium, axis_indices
from systems.dob import DobController, PdGravityController
from systems.exosystem import ReferenceExosystem
from systems.nominal_model import NominalModel
from systems.panda_lcm import (COMMAND_CHANNEL, STATUS_CHANNEL, TIP_FORCE_CHANNEL, ExternalTorqueForce, ForceTorque,
                               PandaCommand, PandaStatus, TipForceEncoder, TorqueCommandEncoder)
from systems.panda_safety import TORQUE_RATE_LIMIT_NM_S, CommandSafety
from systems.position_learner import FixedPositionPolicy, OraclePositionPolicy, PositionLearner, learned_position_policy
from systems.robot import RobotModel
from systems.task_space import DifferentialIkReference, PlantInteractionTorque


@dataclass
class LcmControllerHandles:
    """The controller diagram and its handles: ``cartesian`` (paper mode: the ``FullHandles`` of the
    Cartesian side, for ``collect_cartesian``), ``controller``, ``safety``; loggers (period T) of the
    controller's held torque, F_hat, saturation flags, J^T fe, the sent command and the stop;
    ``contact`` (contact mode: the policy side, :class:`ControllerContact`)."""

    diagram: object
    cartesian: FullHandles
    controller: object
    safety: CommandSafety
    publishers: tuple
    torque_log: object
    disturbance_estimate_log: object
    saturation_log: object
    interaction_log: object
    command_log: object
    contact: "ControllerContact | None" = None
    lcm: object = None

    def take_status(self, root_context) -> None:
        """Move a status waiting on the bus into the status subscribers' state now (before the
        simulator's initialisation, so that the loggers' t = 0 row sees the first status, not the empty
        default message; afterwards the subscribers take messages at the next event time)."""
        self.lcm.HandleSubscriptions(0)
        for name in ("status_subscriber", "status_subscriber_py"):
            subscriber = self.diagram.GetSubsystemByName(name)
            subscriber.ExecuteForcedEvents(subscriber.GetMyMutableContextFromRoot(root_context))

    def publish(self, root_context) -> None:
        """Publish the command (and the tip force) of the current sample now."""
        for publisher in self.publishers:
            publisher.ForcedPublish(publisher.GetMyContextFromRoot(root_context))

    def stop(self, root_context) -> np.ndarray:
        """[stopped, time [s], reason code, status age [s]] of the safety block."""
        return self.safety.GetOutputPort("stop").Eval(self.safety.GetMyContextFromRoot(root_context))


def joint_controller(name: str, config: ScenarioConfig, design, model: NominalModel, pd_gains):
    """The joint controller ``name`` (``dob``, ``no_dob``, ``pd``; ``pd_gains`` = (Kp, Kd))."""
    if name == "pd":
        return PdGravityController(model.gravity_torque, config.T, *pd_gains)
    if name not in ("dob", "no_dob"):
        raise ValueError(f"controllers: expected 'dob', 'no_dob' or 'pd', got {name!r}")
    return DobController.from_design(design, model, T=config.T, use_observer=(name == "dob"))


def _add_status_path(builder: DiagramBuilder, lcm, n: int):
    """PANDA_STATUS -> PandaStatusReceiver -> [q; v]; returns (state port, Python status port, receiver)."""
    cpp = builder.AddNamedSystem("status_subscriber", LcmSubscriberSystem.Make(
        STATUS_CHANNEL, lcmt_panda_status, lcm, use_cpp_serializer=True))
    python = builder.AddNamedSystem("status_subscriber_py", LcmSubscriberSystem.Make(
        STATUS_CHANNEL, PandaStatus, lcm))
    receiver = builder.AddNamedSystem("status_receiver", PandaStatusReceiver(n))
    builder.Connect(cpp.get_output_port(), receiver.get_input_port())
    state = builder.AddNamedSystem("measured_state", Multiplexer([n, n]))
    builder.Connect(receiver.GetOutputPort("position_measured"), state.get_input_port(0))
    builder.Connect(receiver.GetOutputPort("velocity_measured"), state.get_input_port(1))
    return state.get_output_port(), python.get_output_port(), receiver


def _add_command_publisher(builder: DiagramBuilder, lcm, n: int, command_port, clock_offset_s: float):
    """The command encoder and its forced-only ``PANDA_COMMAND`` publisher."""
    encoder = builder.AddNamedSystem("command_encoder", TorqueCommandEncoder(n, clock_offset_s))
    builder.Connect(command_port, encoder.get_input_port())
    command = builder.AddNamedSystem("command_publisher", LcmPublisherSystem.Make(
        COMMAND_CHANNEL, PandaCommand, lcm, publish_triggers={TriggerType.kForced}))
    builder.Connect(encoder.get_output_port(), command.get_input_port())
    return command


def _add_tip_force_publisher(builder: DiagramBuilder, lcm, config: ScenarioConfig, learned, clock_offset_s: float):
    """The held fe(k) of the virtual environment on ``PANDA_SIM_TIP_FORCE`` (forced-only publisher)."""
    held = builder.AddNamedSystem("held_interaction_force", ZeroOrderHold(config.T, 3))
    builder.Connect(learned.impedance.GetOutputPort("interaction_force"), held.get_input_port())
    tip = builder.AddNamedSystem("tip_force_encoder", TipForceEncoder(clock_offset_s))
    builder.Connect(held.get_output_port(), tip.get_input_port())
    force = builder.AddNamedSystem("tip_force_publisher", LcmPublisherSystem.Make(
        TIP_FORCE_CHANNEL, ForceTorque, lcm, publish_triggers={TriggerType.kForced}))
    builder.Connect(tip.get_output_port(), force.get_input_port())
    return force


def _add_joint_side(builder: DiagramBuilder, config: ScenarioConfig, robot: RobotModel, design, model: NominalModel,
                    name: str, pd_gains, state, status, reference, interaction, safety_limits=None):
    """The joint controller ``name`` (state, q_bar_r(k), q_bar_r(k+1), J^T fm) -> ``CommandSafety``
    (``safety_limits``: its (effort (n) [N m], rate [N m/s]); None: the robot's effort limits and
    franka_ros's 1000 N m/s); returns (controller, safety, loggers of torque, F_hat, saturation, J^T fm, command)."""
    n, T = robot.n, config.T
    controller = builder.AddNamedSystem(f"controller_{name}", joint_controller(name, config, design, model, pd_gains))
    builder.Connect(state, controller.GetInputPort("state"))
    builder.Connect(reference.GetOutputPort("reference"), controller.GetInputPort("reference"))
    builder.Connect(reference.GetOutputPort("next_reference"), controller.GetInputPort("next_reference"))
    builder.Connect(interaction.GetOutputPort("generalized_force"), controller.GetInputPort("interaction_torque"))
    effort, rate = (robot.tau_limits, TORQUE_RATE_LIMIT_NM_S) if safety_limits is None else safety_limits
    safety = builder.AddNamedSystem("command_safety", CommandSafety(
        n, T, effort, config.hardware.status_timeout_s, model.gravity_torque, rate))
    builder.Connect(controller.GetOutputPort("torque"), safety.GetInputPort("torque"))
    builder.Connect(status, safety.GetInputPort("status"))
    logs = [LogVectorOutput(controller.GetOutputPort(port), builder, T)
            for port in ("torque", "disturbance_estimate", "saturation_active")]
    logs.append(LogVectorOutput(interaction.GetOutputPort("generalized_force"), builder, T))
    logs.append(LogVectorOutput(safety.GetOutputPort("command"), builder, T))
    return controller, safety, logs


def build_lcm_controller(config: ScenarioConfig, robot: RobotModel, design, model: NominalModel, name: str,
                         lcm, pd_gains=None, include_lqr: bool = True, clock_offset_s: float = 0.0
                         ) -> LcmControllerHandles:
    """The controller diagram of joint controller ``name`` on ``lcm`` (module docstring)."""
    builder = DiagramBuilder()
    builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))
    state, status, _ = _add_status_path(builder, lcm, robot.n)
    handles = add_robot_cartesian_side(builder, config, robot, model, design, include_lqr)
    interaction = builder.AddNamedSystem("interaction_torque", PlantInteractionTorque(
        robot.nominal_plant, robot.end_effector_frame))
    builder.Connect(state, interaction.GetInputPort("state"))
    builder.Connect(add_measured_force(builder, config, handles.learned), interaction.GetInputPort("interaction_force"))
    controller, safety, logs = _add_joint_side(builder, config, robot, design, model, name, pd_gains, state, status,
                                               handles.reference, interaction)
    command = _add_command_publisher(builder, lcm, robot.n, safety.GetOutputPort("command"), clock_offset_s)
    publishers = (command, _add_tip_force_publisher(builder, lcm, config, handles.learned, clock_offset_s))
    diagram = builder.Build()
    diagram.set_name(f"lcm_controller_{name}")
    return LcmControllerHandles(diagram, handles, controller, safety, publishers, *logs, lcm=lcm)


@dataclass
class ControllerContact:
    """Contact mode's blocks in the controller and their loggers (period T): sigma(k), the policy's
    xr(k), xr(k+1), K(k), e(k), the force read from the status fm(k) (learned axes), q_bar_r(k)."""

    axes: tuple
    frame: str
    p_rest: np.ndarray
    policy: PositionLearner | FixedPositionPolicy | OraclePositionPolicy
    force: ExternalTorqueForce
    sigma_log: object
    reference_log: object
    next_reference_log: object
    gain_log: object
    exploration_log: object
    measured_force_log: object
    joint_reference_log: object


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
    for system in (measurement, force):
        builder.Connect(state, system.GetInputPort("state"))
    builder.Connect(external, force.GetInputPort("joint_torque_external"))
    builder.Connect(measurement.GetOutputPort("penetration"), policy.GetInputPort("position"))
    builder.Connect(exosystem.GetOutputPort("sigma"), policy.GetInputPort("sigma"))
    _, next_reference = add_contact_reference(builder, contact, T, policy, np.zeros(len(axes)))
    builder.Connect(next_reference, selection.get_input_port())
    builder.Connect(selection.get_output_port(), reference.GetInputPort("next_position"))

    def log(port):
        return LogVectorOutput(port, builder, T)

    handles = ControllerContact(axes, frame, p_rest, policy, force, log(exosystem.GetOutputPort("sigma")),
                                *(log(policy.GetOutputPort(port)) for port in
                                  ("reference", "next_reference", "gain", "exploration")),
                                log(force.GetOutputPort("axis_force")), log(reference.GetOutputPort("reference")))
    return handles, reference, add_feedforward_force(builder, contact, T, force.GetOutputPort("measured_force"), 3)


def build_lcm_contact_controller(config: ScenarioConfig, robot: RobotModel, design, model: NominalModel, name: str,
                                 lcm, pd_gains=None, clock_offset_s: float = 0.0, safety_limits=None,
                                 exploration=None) -> LcmControllerHandles:
    """Contact mode's controller diagram of joint controller ``name`` (``dob``, ``no_dob``, ``pd``) on
    ``lcm``: ``PandaStatusReceiver`` -> [q; v] and ``torque_external`` -> fm = pinv(J_hat(q)^T) tau_ext
    (``ExternalTorqueForce``) -> the learned loop's ``PositionLearner`` (x(k) by nominal FK), IK, the joint
    controller (+ J_hat^T fm fed forward, as the single diagram) -> ``CommandSafety`` -> ``PANDA_COMMAND``.
    No tip-force channel (the medium is on the station). ``exploration`` = (sample times (N,) [s], e(k)
    (N, n_a)) of a learned episode: the oracle twin's controller instead (``OraclePositionPolicy`` with that
    exploration; its own robot, i.e. its own station and episode).
    ``safety_limits``: ``CommandSafety``'s (effort (n) [N m], rate [N m/s]), default the robot's.
    The handles' ``cartesian`` is None, ``contact`` the policy side."""
    builder = DiagramBuilder()
    builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))
    state, status, receiver = _add_status_path(builder, lcm, robot.n)
    contact, reference, force = _add_contact_policy(builder, config, robot, state,
                                                    receiver.GetOutputPort("torque_external"), exploration)
    interaction = builder.AddNamedSystem("interaction_torque", PlantInteractionTorque(robot.nominal_plant,
                                                                                      contact.frame))
    builder.Connect(state, interaction.GetInputPort("state"))
    builder.Connect(force, interaction.GetInputPort("interaction_force"))
    controller, safety, logs = _add_joint_side(builder, config, robot, design, model, name, pd_gains, state, status,
                                               reference, interaction, safety_limits)
    publishers = (_add_command_publisher(builder, lcm, robot.n, safety.GetOutputPort("command"), clock_offset_s),)
    diagram = builder.Build()
    diagram.set_name(f"lcm_contact_controller_{name}")
    return LcmControllerHandles(diagram, None, controller, safety, publishers, *logs, contact=contact, lcm=lcm)
