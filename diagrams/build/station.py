"""The simulated Panda station: the scenario's true plant behind Drake's Panda LCM blocks.

Commands in (``PANDA_COMMAND``, torque mode): ``PandaCommandReceiver`` -> the driver's rule
(``systems.panda_safety.DriverCommandRule``: an expired, malformed or missing command gives gravity
compensation plus damping) -> the true plant's actuation. Gravity convention: a command is the
*full* joint torque (the controller's law includes G_hat(q)); on a real Panda this is
drake-franka-driver with ``--remove_gravity_compensation`` (docs/hardware.md).

Forces on the plant, each one input: the virtual environment's tip force fe (paper mode, received on
``PANDA_SIM_TIP_FORCE``) as a spatial force at the end effector, the disturbance d(t) of
``robot.disturbance_*`` and any ``extra_generalized_forces`` (contact mode: the contact medium's
J^T f, one more output port added to the generalised-force sum).

Status out (``PANDA_STATUS``, published when the runner says, ``StationHandles.publish_status``):
``PandaStatusSender`` with q, v, the torque as received, the torque applied, and
``joint_torque_external`` = the exact external joint torque J(q)^T fe + d(t) + extras (libfranka's
estimate on a robot; here without its estimation error and filter).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from drake import lcmt_panda_command, lcmt_panda_status
from pydrake.manipulation import PandaCommandReceiver, PandaControlMode, PandaStatusSender
from pydrake.systems.framework import DiagramBuilder, TriggerType
from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem
from pydrake.systems.primitives import Adder, Demultiplexer, LogVectorOutput

from diagrams.build.robot import add_robot_disturbance
from diagrams.config import ScenarioConfig
from systems.panda_lcm import (COMMAND_CHANNEL, STATUS_CHANNEL, TIP_FORCE_CHANNEL, ForceTorque, PandaCommand,
                               TipForceDecoder)
from systems.panda_safety import DriverCommandRule
from systems.robot import RobotModel, build_robot_plant
from systems.task_space import EndEffectorSpatialForce, PlantInteractionTorque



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


def _add_forces(builder: DiagramBuilder, lcm, robot: RobotModel, plant, extra_generalized_forces):
    """Tip force (PANDA_SIM_TIP_FORCE) at the end effector, d(t) + extras on the generalised-force
    port; returns the exact external joint torque's output port."""
    n, frame = robot.n, robot.end_effector_frame
    subscriber = builder.AddNamedSystem("tip_force_subscriber", LcmSubscriberSystem.Make(
        TIP_FORCE_CHANNEL, ForceTorque, lcm))
    decoder = builder.AddNamedSystem("tip_force_decoder", TipForceDecoder())
    builder.Connect(subscriber.get_output_port(), decoder.get_input_port())
    tip = builder.AddNamedSystem("tip_force", EndEffectorSpatialForce(plant, frame))
    builder.Connect(decoder.GetOutputPort("force"), tip.GetInputPort("interaction_force"))
    builder.Connect(tip.GetOutputPort("spatial_forces"), plant.get_applied_spatial_force_input_port())
    generalized = [add_robot_disturbance(builder, robot).get_output_port()] + [make(builder, plant) for make in extra_generalized_forces]
    total = builder.AddNamedSystem("generalized_forces", Adder(len(generalized), n))
    for i, port in enumerate(generalized):
        builder.Connect(port, total.get_input_port(i))
    builder.Connect(total.get_output_port(), plant.get_applied_generalized_force_input_port())
    tip_torque = builder.AddNamedSystem("tip_joint_torque", PlantInteractionTorque(robot.true_plant, frame))
    builder.Connect(plant.get_state_output_port(), tip_torque.GetInputPort("state"))
    builder.Connect(decoder.GetOutputPort("force"), tip_torque.GetInputPort("interaction_force"))
    external = builder.AddNamedSystem("external_torque", Adder(2, n))
    builder.Connect(tip_torque.GetOutputPort("generalized_force"), external.get_input_port(0))
    builder.Connect(total.get_output_port(), external.get_input_port(1))
    return external.get_output_port()


def build_station(config: ScenarioConfig, robot: RobotModel, lcm, clock_offset_s: float = 0.0,
                  extra_generalized_forces: tuple[Callable, ...] = ()) -> StationHandles:
    """The simulated Panda of ``config`` (true plant of ``robot``, at rest at q0) on ``lcm`` (a
    ``DrakeLcm``; ``memq://`` shared with the controller in lock-step). ``clock_offset_s``: added to
    the context time for the driver's expiry (the wall clock at start in real time);
    ``extra_generalized_forces``: ``make(builder, plant) -> OutputPort`` (n) [N m] each."""
    n, T = robot.n, config.T
    builder = DiagramBuilder()
    builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))
    plant = builder.AddNamedSystem("plant", build_robot_plant(robot.config, true_plant=True)[0])
    plant.SetDefaultPositions(robot.q0)
    split = builder.AddNamedSystem("state_split", Demultiplexer([n, n]))
    builder.Connect(plant.get_state_output_port(), split.get_input_port())
    receiver, rule = _add_command_path(builder, lcm, robot, config, plant, split.get_output_port(0), clock_offset_s)
    external = _add_forces(builder, lcm, robot, plant, extra_generalized_forces)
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
    diagram.set_name(f"panda_station_{robot.config.preset}")
    return StationHandles(diagram, plant, rule, publisher, state_log, command_log)
