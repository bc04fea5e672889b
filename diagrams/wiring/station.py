"""The simulated Panda station: the scenario's true plant behind Drake's Panda LCM blocks.

Commands in (``PANDA_COMMAND``, torque mode): ``PandaCommandReceiver`` -> the driver's rule
(``systems.panda_safety.DriverCommandRule``: an expired, malformed or missing command gives the
robot's own gravity compensation plus the driver's damping) -> the true plant's actuation. Gravity
convention: a command is the *full* joint torque (the controller's law includes G_hat(q)); on a real
Panda this is drake-franka-driver with ``--remove_gravity_compensation`` (docs/hardware.md). The hold
of a dropped command is :class:`StationGravity`: the *true* arm's gravity (its model error and welded
payload) plus the payload of ``faults.payload_mass`` from ``faults.payload_time`` on, as a real Panda
compensates with Franka's model and the load set in Desk, not with the controller's nominal model.
The payload fault itself is applied by the runner (:meth:`StationHandles.apply_payload`).

Forces on the plant, each one input: the disturbance d(t) of ``robot.disturbance_*``, any
``extra_generalized_forces`` and, by ``mode``:

- ``"paper"``: the virtual environment's tip force fe (received on ``PANDA_SIM_TIP_FORCE``) as a
  spatial force at the end effector;
- ``"contact"``: the contact medium (``systems.contact_medium.ContactMedium``, the block of the single
  diagram ``diagrams.wiring.robot_contact``: Kelvin-Voigt per learned axis at ``contact.frame``, eq. 69's
  damping per sample) as J^T f on the generalised-force port; no tip-force channel.

Status out (``PANDA_STATUS``, published when the runner says, ``StationHandles.publish_status``):
``PandaStatusSender`` with q, v, the torque as received, the torque applied, and
``joint_torque_external`` **as drake-franka-driver publishes it**: ``sign`` x the external torque in
Drake's convention, ``sign`` the Panda's row of ``systems.robot_conventions.CONVENTIONS`` (-1: Drake's
manipulation/README, "Panda ... negated"; ``lcmtypes/lcmt_panda_status.lcm``: "This is *negative* w.r.t.
the conventions outlined in manipulation/README"). The torque in Drake's convention is:

- paper mode: the exact external joint torque J(q)^T fe + d(t) + extras (libfranka's estimate
  without its estimation error and filter);
- contact mode: the robot's estimate. ``systems.force_estimate.JointTorqueForceEstimate`` (the single
  diagram's block, same seed) forms f_hat = pinv(J_hat^T)(tau_model(q, v, vdot) - tau_J) from the nominal
  model, tau_J the torque applied, averaged over the sample, plus ``faults.joint_torque_noise_std``, through
  the driver's 100 Hz filter; the status carries its joint torque J_hat(q)^T f_hat (``PlantInteractionTorque``
  on the nominal model at the contact frame), from which the controller's pinv(J_hat(q)^T) recovers
  f_hat to round-off. A real Panda's ``tau_ext_hat_filtered`` also holds the components no force at the
  frame explains (docs/hardware.md "Contact mode over LCM").
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from drake import lcmt_panda_command, lcmt_panda_status
from pydrake.manipulation import PandaCommandReceiver, PandaControlMode, PandaStatusSender
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import DiagramBuilder, TriggerType
from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem
from pydrake.systems.primitives import Adder, Demultiplexer, Gain, LogVectorOutput

from diagrams.wiring.robot import add_robot_disturbance
from diagrams.wiring.robot_contact import DEFAULT_FORCE_SOURCE
from diagrams.config import ScenarioConfig
from systems.payload import add_point_mass, point_mass_gravity
from systems.contact_medium import ContactMedium, FrameKinematics, frame_by_name
from systems.force_estimate import JointTorqueForceEstimate
from systems.panda_lcm import (COMMAND_CHANNEL, STATUS_CHANNEL, TIP_FORCE_CHANNEL, ForceTorque, PandaCommand,
                               PandaStatus, TipForceDecoder)
from systems.panda_safety import DriverCommandRule
from systems.panda_status import JOINT_FIELDS
from systems.robot import RobotModel, build_robot_plant
from systems.robot_conventions import CONVENTIONS, RobotConventions
from systems.sensors import AveragingForceSensor
from systems.task_space import EndEffectorSpatialForce, PlantInteractionTorque

MODES = ("paper", "contact")


@dataclass
class StationContact:
    """Contact mode's blocks on the station and their loggers (period T): the true penetration x(kT)
    per learned axis, the true force averaged over [(k-1)T, kT] (at kT), the medium's [Ce..., Ke...]
    and the estimate f_hat (3) the status carries (as -J_hat^T f_hat: ``StationHandles.external_torque_log``)."""

    axes: tuple
    frame: str
    p_rest: np.ndarray
    medium: ContactMedium
    estimate: JointTorqueForceEstimate
    penetration_log: object
    average_force_log: object
    parameters_log: object
    estimate_log: object


class StationGravity:
    """The robot's own gravity compensation (n) [N m] at (q, t): G of the *true* plant (its model error
    and welded payload) plus, from ``payload_time`` [s] of the station's clock on, the torque holding
    ``payload_mass`` [kg] at ``frame`` (``systems.payload.point_mass_gravity``). Pure function of its
    arguments (the plants' per-thread scratch contexts)."""

    def __init__(self, robot: RobotModel, frame: str, payload_mass: float = 0.0, payload_time: float | None = None):
        self.robot, self.payload_mass = robot, float(payload_mass)
        self.payload_time = None if payload_time is None or payload_mass <= 0 else float(payload_time)
        self.kinematics = FrameKinematics(robot.true_plant, frame)
        self.gravity = np.asarray(robot.true_plant.gravity_field().gravity_vector(), dtype=float)

    def __call__(self, q: np.ndarray, t: float) -> np.ndarray:
        torque = self.robot.gravity_torque(q, true_plant=True)
        if self.payload_time is not None and t >= self.payload_time - 1e-12:
            torque = torque + point_mass_gravity(self.kinematics.evaluate(q)[1], self.payload_mass, self.gravity)
        return torque


@dataclass
class StationHandles:
    """The station's diagram and what a runner reads: ``plant``; ``status_publisher`` (forced
    publishes only); loggers (period T) of the plant state, of the driver rule's ``log`` and of the
    published ``joint_torque_external``; ``conventions`` (the signs it publishes with); ``payload``
    ((mass [kg], time [s], frame) of ``faults.payload_*``, or None); ``ports`` (the status's signals)."""

    diagram: object
    plant: object
    rule: DriverCommandRule
    status_publisher: LcmPublisherSystem
    state_log: object
    command_log: object
    external_torque_log: object = None
    contact: StationContact | None = None
    lcm: object = None
    conventions: RobotConventions = CONVENTIONS["panda"]
    payload: tuple | None = None
    ports: dict | None = None

    def publish_status(self, root_context, fault: str | None = None) -> None:
        """Publish one ``lcmt_panda_status`` of the station's state now (``PandaStatusSender``); with
        ``fault`` ``"nan"`` (NaN in ``joint_position``) or ``"wrong_joints"`` (the first n - 1 joints only)
        the same status built in Python (:meth:`status_message`) and spoiled so."""
        if fault is None:
            self.status_publisher.ForcedPublish(self.status_publisher.GetMyContextFromRoot(root_context))
            return
        self.lcm.Publish(STATUS_CHANNEL, spoil_status(self.status_message(root_context), fault).encode())

    def status_message(self, root_context) -> PandaStatus:
        """The status ``PandaStatusSender`` publishes now, built in Python from the same signals (utime
        truncated to the microsecond as the C++ sender's conversion; its unconnected inputs zero)."""
        values = {name: [float(v) for v in port.Eval(port.get_system().GetMyContextFromRoot(root_context))]
                  for name, port in self.ports.items()}
        n = len(values["position"])
        message = PandaStatus()
        message.utime, message.num_joints = int(root_context.get_time() * 1e6), n
        message.joint_position, message.joint_velocity = values["position"], values["velocity"]
        message.joint_position_desired, message.joint_velocity_desired = [0.0] * n, [0.0] * n
        message.joint_acceleration_desired = [0.0] * n
        message.joint_torque, message.joint_torque_desired = values["measured"], values["commanded"]
        message.joint_torque_external = values["external"]
        message.control_command_success_rate, message.robot_mode, message.robot_utime = 0.0, 0, 0
        message.control_mode = 0
        return message

    def apply_payload(self, root_context) -> None:
        """Add ``faults.payload_mass`` at the end effector of the station's plant now (the runner calls
        it at ``faults.payload_time``; the driver's hold, :class:`StationGravity`, knows it from then on)."""
        if self.payload is not None:
            mass, _, frame = self.payload
            add_point_mass(self.plant, self.plant.GetMyMutableContextFromRoot(root_context), frame, mass)


def spoil_status(message: PandaStatus, fault: str | None) -> PandaStatus:
    """``message`` with the status fault ``fault``: ``"nan"`` (NaN in ``joint_position[0]``),
    ``"wrong_joints"`` (num_joints and every joint array one entry short), None (unchanged)."""
    if fault == "nan":
        message.joint_position = [float("nan")] + list(message.joint_position[1:])
    elif fault == "wrong_joints":
        message.num_joints = message.num_joints - 1
        for name in JOINT_FIELDS:
            setattr(message, name, list(getattr(message, name))[:message.num_joints])
    elif fault is not None:
        raise ValueError(f"fault must be None, 'nan' or 'wrong_joints', got {fault!r}")
    return message


def station_gravity(config: ScenarioConfig, robot: RobotModel) -> StationGravity:
    """The :class:`StationGravity` of ``config``'s payload fault at the robot's end effector."""
    faults = config.faults
    return StationGravity(robot, robot.end_effector_frame, faults.payload_mass, faults.payload_time)


def _add_command_path(builder: DiagramBuilder, lcm, robot: RobotModel, config: ScenarioConfig, plant, q_port,
                      clock_offset_s: float, hold_gravity: Callable):
    """PANDA_COMMAND -> PandaCommandReceiver and the driver's rule -> plant actuation."""
    n = robot.n
    cpp = builder.AddNamedSystem("command_subscriber", LcmSubscriberSystem.Make(
        COMMAND_CHANNEL, lcmt_panda_command, lcm, use_cpp_serializer=True))
    python = builder.AddNamedSystem("command_subscriber_py", LcmSubscriberSystem.Make(
        COMMAND_CHANNEL, PandaCommand, lcm))
    receiver = builder.AddNamedSystem("command_receiver", PandaCommandReceiver(n, PandaControlMode.kTorque))
    builder.Connect(cpp.get_output_port(), receiver.GetInputPort("lcmt_panda_command"))
    builder.Connect(q_port, receiver.GetInputPort("position_measured"))
    rule = builder.AddNamedSystem("driver_rule", DriverCommandRule(
        n, hold_gravity, expire_s=config.hardware.expire_s, clock_offset_s=clock_offset_s))
    builder.Connect(python.get_output_port(), rule.GetInputPort("command"))
    builder.Connect(receiver.GetOutputPort("torque"), rule.GetInputPort("torque_commanded"))
    builder.Connect(plant.get_state_output_port(), rule.GetInputPort("state"))
    builder.Connect(rule.GetOutputPort("actuation"), plant.get_actuation_input_port())
    return receiver, rule


def contact_rest_point(robot: RobotModel, frame: str) -> np.ndarray:
    """(3,) [m] the medium's rest point: ``frame``'s origin at q0 on the nominal model (as the single
    diagram, ``diagrams.wiring.robot_contact``)."""
    state = np.concatenate([robot.q0, np.zeros(robot.nominal_plant.num_velocities())])
    return FrameKinematics(robot.nominal_plant, frame).evaluate(state)[0]


def check_contact_force_source(config: ScenarioConfig) -> None:
    """ValueError naming the field unless contact mode can run over LCM: ``contact.force_source`` must be
    ``"joint_torque"`` (over LCM the force comes from the status's ``joint_torque_external``; a wrist
    sensor has no channel here), and the start-up sign check (``hardware.force_sign_check_s``) must end
    before the learner's warm-up (``contact.warmup_steps`` samples), before the policy uses its force fit."""
    source = config.contact.force_source or DEFAULT_FORCE_SOURCE
    if source != "joint_torque":
        raise ValueError(f"contact.force_source: over LCM the controller reads the force from the status's "
                         f"joint_torque_external ('joint_torque'), got {source!r} (a wrist sensor has no LCM "
                         f"channel here)")
    warmup_s = config.contact.warmup_steps * config.T
    if config.hardware.force_sign_check_s > warmup_s + 1e-9:
        raise ValueError(f"hardware.force_sign_check_s: the force's sign check must end before the learner's "
                         f"warm-up (contact.warmup_steps x T = {warmup_s:g} s), got {config.hardware.force_sign_check_s:g} s")


def _add_contact(builder: DiagramBuilder, config: ScenarioConfig, robot: RobotModel, plant, actuation):
    """The medium on the true plant and the robot's estimate of the external joint torque (module
    docstring); returns (``StationContact``, J^T f port (n), published torque port (n))."""
    check_contact_force_source(config)
    contact, T = config.contact, config.T
    contact.check_sample_period(T)
    frame = contact.frame or robot.end_effector_frame
    frame_by_name(robot.nominal_plant, frame)
    p_rest = contact_rest_point(robot, frame)
    medium = builder.AddNamedSystem("medium", ContactMedium(plant, frame, p_rest, config.environment.profile(), T,
                                                            contact.axes))
    builder.Connect(plant.get_state_output_port(), medium.GetInputPort("state"))
    truth = builder.AddNamedSystem("true_average_force", AveragingForceSensor(len(medium.index), T))
    builder.Connect(medium.GetOutputPort("axis_force"), truth.GetInputPort("force"))
    estimate = builder.AddNamedSystem("joint_torque_estimate", JointTorqueForceEstimate(
        robot.nominal_plant, frame, T, config.faults.joint_torque_noise_std, config.faults.seed, axes=contact.axes))
    builder.Connect(plant.get_state_output_port(), estimate.GetInputPort("state"))
    builder.Connect(plant.get_generalized_acceleration_output_port(), estimate.GetInputPort("acceleration"))
    builder.Connect(actuation, estimate.GetInputPort("joint_torque"))
    published = builder.AddNamedSystem("external_torque", PlantInteractionTorque(robot.nominal_plant, frame))
    builder.Connect(plant.get_state_output_port(), published.GetInputPort("state"))
    builder.Connect(estimate.GetOutputPort("measured_force"), published.GetInputPort("interaction_force"))
    external = published.GetOutputPort("generalized_force")

    def log(port):
        return LogVectorOutput(port, builder, T)

    handles = StationContact(contact.axes, frame, p_rest, medium, estimate, log(medium.GetOutputPort("penetration")),
                             log(truth.GetOutputPort("average_force")), log(medium.GetOutputPort("parameters")),
                             log(estimate.GetOutputPort("measured_force")))
    return handles, medium.GetOutputPort("generalized_force"), external


def _add_tip_force(builder: DiagramBuilder, lcm, robot: RobotModel, plant):
    """PANDA_SIM_TIP_FORCE -> a spatial force at the end effector; returns the decoded force port (3)."""
    subscriber = builder.AddNamedSystem("tip_force_subscriber", LcmSubscriberSystem.Make(
        TIP_FORCE_CHANNEL, ForceTorque, lcm))
    decoder = builder.AddNamedSystem("tip_force_decoder", TipForceDecoder())
    builder.Connect(subscriber.get_output_port(), decoder.get_input_port())
    tip = builder.AddNamedSystem("tip_force", EndEffectorSpatialForce(plant, robot.end_effector_frame))
    builder.Connect(decoder.GetOutputPort("force"), tip.GetInputPort("interaction_force"))
    builder.Connect(tip.GetOutputPort("spatial_forces"), plant.get_applied_spatial_force_input_port())
    return decoder.GetOutputPort("force")


def _add_generalized_forces(builder: DiagramBuilder, robot: RobotModel, plant, ports: list):
    """d(t) + ``ports`` (each (n) [N m]) on the plant's generalised-force port; returns the sum's port."""
    generalized = [add_robot_disturbance(builder, robot).get_output_port()] + ports
    total = builder.AddNamedSystem("generalized_forces", Adder(len(generalized), robot.n))
    for i, port in enumerate(generalized):
        builder.Connect(port, total.get_input_port(i))
    builder.Connect(total.get_output_port(), plant.get_applied_generalized_force_input_port())
    return total.get_output_port()


def _exact_external_torque(builder: DiagramBuilder, robot: RobotModel, plant, tip_force, generalized):
    """Paper mode's ``joint_torque_external``: J(q)^T fe (true plant) + the generalised forces."""
    tip_torque = builder.AddNamedSystem("tip_joint_torque", PlantInteractionTorque(robot.true_plant,
                                                                                   robot.end_effector_frame))
    builder.Connect(plant.get_state_output_port(), tip_torque.GetInputPort("state"))
    builder.Connect(tip_force, tip_torque.GetInputPort("interaction_force"))
    external = builder.AddNamedSystem("external_torque", Adder(2, robot.n))
    builder.Connect(tip_torque.GetOutputPort("generalized_force"), external.get_input_port(0))
    builder.Connect(generalized, external.get_input_port(1))
    return external.get_output_port()


def _add_status_sender(builder: DiagramBuilder, lcm, robot: RobotModel, conventions: RobotConventions, split,
                       receiver, rule, external) -> tuple:
    """``PandaStatusSender`` with the driver's signs (module docstring) and its forced-only publisher;
    returns (publisher, the published external torque port, the status's signal ports by name)."""
    n = robot.n
    measured = builder.AddNamedSystem("measured_torque_sign", Gain(float(conventions.measured_torque_sign), n))
    builder.Connect(rule.GetOutputPort("actuation"), measured.get_input_port())
    published = builder.AddNamedSystem("external_torque_sign", Gain(float(conventions.external_torque_sign), n))
    builder.Connect(external, published.get_input_port())
    sender = builder.AddNamedSystem("status_sender", PandaStatusSender(n))
    ports = {"position": split.get_output_port(0), "velocity": split.get_output_port(1),
             "commanded": receiver.GetOutputPort("torque"), "measured": measured.get_output_port(),
             "external": published.get_output_port()}
    for name, port in zip(("position_measured", "velocity_measured", "torque_commanded", "torque_measured",
                           "torque_external"), ports.values()):
        builder.Connect(port, sender.GetInputPort(name))
    publisher = builder.AddNamedSystem("status_publisher", LcmPublisherSystem.Make(
        STATUS_CHANNEL, lcmt_panda_status, lcm, use_cpp_serializer=True, publish_triggers={TriggerType.kForced}))
    builder.Connect(sender.get_output_port(), publisher.get_input_port())
    return publisher, published.get_output_port(), ports


def build_station(config: ScenarioConfig, robot: RobotModel, lcm, clock_offset_s: float = 0.0,
                  extra_generalized_forces: tuple[Callable, ...] = (), mode: str = "paper",
                  time_step: float = 0.0, hold_gravity: Callable | None = None) -> StationHandles:
    """The simulated Panda of ``config`` (true plant of ``robot``, at rest at q0) on ``lcm`` (a
    ``DrakeLcm``; ``memq://`` shared with the controller in lock-step). ``clock_offset_s``: added to
    the context time for the driver's expiry (``DriverCommandRule.set_clock_offset`` changes it);
    ``extra_generalized_forces``: ``make(builder, plant) -> OutputPort`` (n) [N m] each; ``mode``:
    ``"paper"`` (the tip force) or ``"contact"`` (the medium and the estimated external torque);
    ``time_step`` [s]: the plant's (0: continuous, as in lock-step); ``hold_gravity(q, t)`` [N m]: the
    gravity of the driver's hold (default :func:`station_gravity`, the robot's own; tests pass the nominal
    model's to show what a hold on the controller's model does)."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    n, T = robot.n, config.T
    builder = DiagramBuilder()
    builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))
    plant = builder.AddNamedSystem("plant", build_robot_plant(robot.config, true_plant=True,
                                                              plant=MultibodyPlant(time_step))[0])
    plant.SetDefaultPositions(robot.q0)
    split = builder.AddNamedSystem("state_split", Demultiplexer([n, n]))
    builder.Connect(plant.get_state_output_port(), split.get_input_port())
    receiver, rule = _add_command_path(builder, lcm, robot, config, plant, split.get_output_port(0), clock_offset_s,
                                       station_gravity(config, robot) if hold_gravity is None else hold_gravity)
    extras = [make(builder, plant) for make in extra_generalized_forces]
    contact = None
    if mode == "contact":
        contact, medium_force, external = _add_contact(builder, config, robot, plant, rule.GetOutputPort("actuation"))
        _add_generalized_forces(builder, robot, plant, [medium_force] + extras)
    else:
        tip_force = _add_tip_force(builder, lcm, robot, plant)
        generalized = _add_generalized_forces(builder, robot, plant, extras)
        external = _exact_external_torque(builder, robot, plant, tip_force, generalized)
    conventions = CONVENTIONS["panda"]   # the messages are drake-franka-driver's
    publisher, published, ports = _add_status_sender(builder, lcm, robot, conventions, split, receiver, rule,
                                                     external)
    state_log = LogVectorOutput(plant.get_state_output_port(), builder, T)
    command_log = LogVectorOutput(rule.GetOutputPort("log"), builder, T)
    external_log = LogVectorOutput(published, builder, T)
    diagram = builder.Build()
    diagram.set_name(f"panda_station_{robot.config.preset}" + ("_contact" if contact is not None else ""))
    faults = config.faults
    payload = ((faults.payload_mass, faults.payload_time, robot.end_effector_frame)
               if faults.payload_mass > 0 and faults.payload_time is not None else None)
    return StationHandles(diagram, plant, rule, publisher, state_log, command_log, external_log, contact, lcm,
                          conventions, payload, ports)
