"""The simulated Panda station: the scenario's true plant behind Drake's Panda LCM blocks.

Commands in (``PANDA_COMMAND``, torque mode): ``PandaCommandReceiver`` -> the driver's rule
(``systems.panda_safety.DriverCommandRule``: an expired, malformed or missing command gives gravity
compensation plus damping) -> the true plant's actuation. Gravity convention: a command is the
*full* joint torque (the controller's law includes G_hat(q)); on a real Panda this is
drake-franka-driver with ``--remove_gravity_compensation`` (docs/hardware.md).

Forces on the plant, each one input: the disturbance d(t) of ``robot.disturbance_*``, any
``extra_generalized_forces`` and, by ``mode``:

- ``"paper"``: the virtual environment's tip force fe (received on ``PANDA_SIM_TIP_FORCE``) as a
  spatial force at the end effector;
- ``"contact"``: the contact medium (``systems.contact_medium.ContactMedium``, the block of the single
  diagram ``diagrams.wiring.robot_contact``: Kelvin-Voigt per learned axis at ``contact.frame``, eq. 69's
  damping per sample) as J^T f on the generalised-force port; no tip-force channel.

Status out (``PANDA_STATUS``, published when the runner says, ``StationHandles.publish_status``):
``PandaStatusSender`` with q, v, the torque as received, the torque applied, and
``joint_torque_external``:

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
from pydrake.systems.framework import DiagramBuilder, TriggerType
from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem
from pydrake.systems.primitives import Adder, Demultiplexer, LogVectorOutput

from diagrams.wiring.robot import add_robot_disturbance
from diagrams.wiring.robot_contact import DEFAULT_FORCE_SOURCE
from diagrams.config import ScenarioConfig
from systems.contact_medium import ContactMedium, FrameKinematics, frame_by_name
from systems.force_estimate import JointTorqueForceEstimate
from systems.panda_lcm import (COMMAND_CHANNEL, STATUS_CHANNEL, TIP_FORCE_CHANNEL, ForceTorque, PandaCommand,
                               TipForceDecoder)
from systems.panda_safety import DriverCommandRule
from systems.robot import RobotModel, build_robot_plant
from systems.sensors import AveragingForceSensor
from systems.task_space import EndEffectorSpatialForce, PlantInteractionTorque

MODES = ("paper", "contact")


@dataclass
class StationContact:
    """Contact mode's blocks on the station and their loggers (period T): the true penetration x(kT)
    per learned axis, the true force averaged over [(k-1)T, kT] (at kT), the medium's [Ce..., Ke...],
    the published ``joint_torque_external`` (n) and the estimate f_hat (3) it carries."""

    axes: tuple
    frame: str
    p_rest: np.ndarray
    medium: ContactMedium
    estimate: JointTorqueForceEstimate
    penetration_log: object
    average_force_log: object
    parameters_log: object
    external_torque_log: object
    estimate_log: object



@dataclass
class StationHandles:
    """The station's diagram and what a runner reads: ``plant``; ``status_publisher`` (forced
    publishes only); loggers (period T) of the plant state and of the driver rule's ``log``."""

    diagram: object
    plant: object
    rule: DriverCommandRule
    status_publisher: LcmPublisherSystem
    state_log: object
    command_log: object
    contact: StationContact | None = None

    def publish_status(self, root_context) -> None:
        """Publish one ``lcmt_panda_status`` of the station's state now."""
        self.status_publisher.ForcedPublish(self.status_publisher.GetMyContextFromRoot(root_context))


def _add_command_path(builder: DiagramBuilder, lcm, robot: RobotModel, config: ScenarioConfig, plant, q_port,
                      clock_offset_s: float):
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
        n, robot.gravity_torque, expire_s=config.hardware.expire_s, clock_offset_s=clock_offset_s))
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
    """ValueError naming ``contact.force_source`` unless it is ``"joint_torque"`` (over LCM the force
    comes from the status's ``joint_torque_external``; a wrist sensor has no channel here)."""
    source = config.contact.force_source or DEFAULT_FORCE_SOURCE
    if source != "joint_torque":
        raise ValueError(f"contact.force_source: over LCM the controller reads the force from the status's "
                         f"joint_torque_external ('joint_torque'), got {source!r} (a wrist sensor has no LCM "
                         f"channel here)")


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
                             log(external), log(estimate.GetOutputPort("measured_force")))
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


def build_station(config: ScenarioConfig, robot: RobotModel, lcm, clock_offset_s: float = 0.0,
                  extra_generalized_forces: tuple[Callable, ...] = (), mode: str = "paper") -> StationHandles:
    """The simulated Panda of ``config`` (true plant of ``robot``, at rest at q0) on ``lcm`` (a
    ``DrakeLcm``; ``memq://`` shared with the controller in lock-step). ``clock_offset_s``: added to
    the context time for the driver's expiry (the wall clock at start in real time);
    ``extra_generalized_forces``: ``make(builder, plant) -> OutputPort`` (n) [N m] each; ``mode``:
    ``"paper"`` (the tip force) or ``"contact"`` (the medium and the estimated external torque)."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    n, T = robot.n, config.T
    builder = DiagramBuilder()
    builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))
    plant = builder.AddNamedSystem("plant", build_robot_plant(robot.config, true_plant=True)[0])
    plant.SetDefaultPositions(robot.q0)
    split = builder.AddNamedSystem("state_split", Demultiplexer([n, n]))
    builder.Connect(plant.get_state_output_port(), split.get_input_port())
    receiver, rule = _add_command_path(builder, lcm, robot, config, plant, split.get_output_port(0), clock_offset_s)
    extras = [make(builder, plant) for make in extra_generalized_forces]
    contact = None
    if mode == "contact":
        contact, medium_force, external = _add_contact(builder, config, robot, plant, rule.GetOutputPort("actuation"))
        _add_generalized_forces(builder, robot, plant, [medium_force] + extras)
    else:
        tip_force = _add_tip_force(builder, lcm, robot, plant)
        generalized = _add_generalized_forces(builder, robot, plant, extras)
        external = _exact_external_torque(builder, robot, plant, tip_force, generalized)
    sender = builder.AddNamedSystem("status_sender", PandaStatusSender(n))
    builder.Connect(split.get_output_port(0), sender.GetInputPort("position_measured"))
    builder.Connect(split.get_output_port(1), sender.GetInputPort("velocity_measured"))
    builder.Connect(receiver.GetOutputPort("torque"), sender.GetInputPort("torque_commanded"))
    builder.Connect(rule.GetOutputPort("actuation"), sender.GetInputPort("torque_measured"))
    builder.Connect(external, sender.GetInputPort("torque_external"))
    publisher = builder.AddNamedSystem("status_publisher", LcmPublisherSystem.Make(
        STATUS_CHANNEL, lcmt_panda_status, lcm, use_cpp_serializer=True, publish_triggers={TriggerType.kForced}))
    builder.Connect(sender.get_output_port(), publisher.get_input_port())
    state_log = LogVectorOutput(plant.get_state_output_port(), builder, T)
    command_log = LogVectorOutput(rule.GetOutputPort("log"), builder, T)
    diagram = builder.Build()
    diagram.set_name(f"panda_station_{robot.config.preset}" + ("_contact" if contact is not None else ""))
    return StationHandles(diagram, plant, rule, publisher, state_log, command_log, contact)
