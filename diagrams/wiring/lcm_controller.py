"""The controller as an LCM client of a Panda: status in, torque commands out, nothing else shared.

``PANDA_STATUS`` -> ``PandaStatusReceiver`` -> [q; v] -> the blocks of the single robot diagram
(``diagrams.run.robot_run.build_robot_diagram``: exosystem, learned Cartesian loop (+ LQR twin),
reference smoother, ``DifferentialIkReference``, ``PlantInteractionTorque`` on the nominal model, one
joint controller: DOB, DOB off or PD + nominal gravity) -> ``systems.panda_safety.CommandSafety``
(finite, effort and rate limits, the URDF's joint limits; on any stop the driver's hold, then silence) ->
``TorqueCommandEncoder`` -> ``PANDA_COMMAND`` (torque mode). The held fe(k) of the virtual environment
goes to ``PANDA_SIM_TIP_FORCE`` (paper mode). Both publishers publish only when the runner says
(``LcmControllerHandles.publish``), after the sample's updates and while ``CommandSafety``'s ``publish``
output is 1: the command of sample k leaves with tau(k).

**Statuses the controller cannot use never reach it.** The status subscribers listen on a bus of the
controller's own (``status_lcm``, ``memq://``), not on the robot's: the runner's
``diagrams.run.status_gate.StatusGate`` reads the robot's bus, checks each status
(``systems.panda_status``) and forwards only the usable ones; a refused status is a stop the runner
requests on the diagram's input ``stop_request`` (a code of ``systems.panda_stops``), as are Ctrl-C and
the end of a real-time run.

Contact mode: ``diagrams.wiring.lcm_contact_controller``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from drake import lcmt_panda_status
from pydrake.lcm import DrakeLcm
from pydrake.manipulation import PandaStatusReceiver
from pydrake.systems.framework import DiagramBuilder, TriggerType
from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem
from pydrake.systems.primitives import LogVectorOutput, Multiplexer, ZeroOrderHold

from diagrams.wiring.full import FullHandles
from diagrams.wiring.robot import add_measured_force, add_robot_cartesian_side
from diagrams.config import ScenarioConfig
from systems.dob import DobController, PdGravityController
from systems.nominal_model import NominalModel
from systems.panda_lcm import (COMMAND_CHANNEL, STATUS_CHANNEL, TIP_FORCE_CHANNEL, ForceTorque, PandaCommand,
                               PandaStatus, TipForceEncoder, TorqueCommandEncoder)
from systems.panda_safety import (TORQUE_RATE_LIMIT_NM_S, CommandSafety, HoldRule, JointLimits, StopRequests,
                                  driver_damping)
from systems.robot import RobotModel
from systems.task_space import PlantInteractionTorque


@dataclass
class LcmControllerHandles:
    """The controller diagram and its handles: ``cartesian`` (paper mode: the ``FullHandles`` of the
    Cartesian side, for ``collect_cartesian``), ``controller``, ``safety``; loggers (period T) of the
    controller's held torque, F_hat, saturation flags, J^T fe and the sent command; ``contact`` (contact
    mode: the policy side, ``diagrams.wiring.lcm_contact_controller.ControllerContact``); ``lcm`` the
    robot's bus (commands), ``status_lcm`` the controller's own bus (the statuses the gate forwarded)."""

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
    contact: object = None
    lcm: object = None
    status_lcm: object = None
    tip_force: object = None   # paper mode: the held fe(k) port (3) [N]

    def take_status(self, root_context) -> None:
        """Move a status waiting on the controller's bus into the status subscribers' state now (before
        the simulator's initialisation, so that the loggers' t = 0 row sees the first status, not the
        empty default message; afterwards the subscribers take messages at the next event time)."""
        self.status_lcm.HandleSubscriptions(0)
        for name in ("status_subscriber", "status_subscriber_py"):
            subscriber = self.diagram.GetSubsystemByName(name)
            subscriber.ExecuteForcedEvents(subscriber.GetMyMutableContextFromRoot(root_context))

    def request_stop(self, root_context, code: int) -> None:
        """Ask ``CommandSafety`` to stop at its next update (``code`` of ``systems.panda_stops``; 0: none)."""
        self.diagram.GetInputPort("stop_request").FixValue(root_context, [float(code)])

    def publishing(self, root_context) -> bool:
        """Whether the current sample's command is to be sent (``CommandSafety``'s ``publish``)."""
        return bool(self.safety.GetOutputPort("publish").Eval(self.safety.GetMyContextFromRoot(root_context))[0] > 0.5)

    def command(self, root_context) -> np.ndarray:
        """The command (n) [N m] of the current sample (``CommandSafety``'s ``command``)."""
        return np.asarray(self.safety.GetOutputPort("command").Eval(self.safety.GetMyContextFromRoot(root_context)))

    def publish(self, root_context) -> bool:
        """Publish the command (and the tip force) of the current sample now, while ``publishing``
        (stamped with the context time: the lock-step's clock). Returns whether it published."""
        if not self.publishing(root_context):
            return False
        for publisher in self.publishers:
            publisher.ForcedPublish(publisher.GetMyContextFromRoot(root_context))
        return True

    def stop(self, root_context) -> np.ndarray:
        """[stopped, time [s], reason code, status age [s], joint index (or -1), value] of the safety block."""
        return self.safety.GetOutputPort("stop").Eval(self.safety.GetMyContextFromRoot(root_context))


def joint_controller(name: str, config: ScenarioConfig, design, model: NominalModel, pd_gains):
    """The joint controller ``name`` (``dob``, ``no_dob``, ``pd``; ``pd_gains`` = (Kp, Kd))."""
    if name == "pd":
        return PdGravityController(model.gravity_torque, config.T, *pd_gains)
    if name not in ("dob", "no_dob"):
        raise ValueError(f"controllers: expected 'dob', 'no_dob' or 'pd', got {name!r}")
    return DobController.from_design(design, model, T=config.T, use_observer=(name == "dob"))


def add_status_path(builder: DiagramBuilder, status_lcm, n: int):
    """PANDA_STATUS (on the controller's own bus) -> PandaStatusReceiver -> [q; v]; returns (state port,
    Python status port, receiver)."""
    builder.AddNamedSystem("lcm", LcmInterfaceSystem(status_lcm))
    cpp = builder.AddNamedSystem("status_subscriber", LcmSubscriberSystem.Make(
        STATUS_CHANNEL, lcmt_panda_status, status_lcm, use_cpp_serializer=True))
    python = builder.AddNamedSystem("status_subscriber_py", LcmSubscriberSystem.Make(
        STATUS_CHANNEL, PandaStatus, status_lcm))
    receiver = builder.AddNamedSystem("status_receiver", PandaStatusReceiver(n))
    builder.Connect(cpp.get_output_port(), receiver.get_input_port())
    state = builder.AddNamedSystem("measured_state", Multiplexer([n, n]))
    builder.Connect(receiver.GetOutputPort("position_measured"), state.get_input_port(0))
    builder.Connect(receiver.GetOutputPort("velocity_measured"), state.get_input_port(1))
    return state.get_output_port(), python.get_output_port(), receiver


def add_command_publisher(builder: DiagramBuilder, lcm, n: int, command_port, clock_offset_s: float = 0.0):
    """The command encoder and its forced-only ``PANDA_COMMAND`` publisher."""
    encoder = builder.AddNamedSystem("command_encoder", TorqueCommandEncoder(n, clock_offset_s))
    builder.Connect(command_port, encoder.get_input_port())
    command = builder.AddNamedSystem("command_publisher", LcmPublisherSystem.Make(
        COMMAND_CHANNEL, PandaCommand, lcm, publish_triggers={TriggerType.kForced}))
    builder.Connect(encoder.get_output_port(), command.get_input_port())
    return command


def _add_tip_force_publisher(builder: DiagramBuilder, lcm, config: ScenarioConfig, learned):
    """The held fe(k) of the virtual environment on ``PANDA_SIM_TIP_FORCE`` (forced-only publisher);
    returns (publisher, the held force port)."""
    held = builder.AddNamedSystem("held_interaction_force", ZeroOrderHold(config.T, 3))
    builder.Connect(learned.impedance.GetOutputPort("interaction_force"), held.get_input_port())
    tip = builder.AddNamedSystem("tip_force_encoder", TipForceEncoder())
    builder.Connect(held.get_output_port(), tip.get_input_port())
    force = builder.AddNamedSystem("tip_force_publisher", LcmPublisherSystem.Make(
        TIP_FORCE_CHANNEL, ForceTorque, lcm, publish_triggers={TriggerType.kForced}))
    builder.Connect(tip.get_output_port(), force.get_input_port())
    return force, held.get_output_port()


def add_stop_requests(builder: DiagramBuilder, safety: CommandSafety, requests: tuple = ()) -> None:
    """``CommandSafety``'s ``stop_request``: the diagram's exported input ``stop_request`` (the runner's),
    then each of ``requests`` (output ports of 1: codes of checks inside the diagram), first non-zero wins."""
    combined = builder.AddNamedSystem("stop_requests", StopRequests(1 + len(requests)))
    builder.ExportInput(combined.get_input_port(0), "stop_request")
    for i, port in enumerate(requests):
        builder.Connect(port, combined.get_input_port(i + 1))
    builder.Connect(combined.get_output_port(), safety.GetInputPort("stop_request"))


def add_joint_side(builder: DiagramBuilder, config: ScenarioConfig, robot: RobotModel, design, model: NominalModel,
                   name: str, pd_gains, state, status, reference, interaction, safety_limits=None):
    """The joint controller ``name`` (state, q_bar_r(k), q_bar_r(k+1), J^T fm) -> ``CommandSafety``
    (``safety_limits``: its (effort (n) [N m], rate [N m/s]); None: the robot's effort limits and
    franka_ros's 1000 N m/s; the URDF's joint limits with ``hardware``'s margins; the driver's damping
    for ``hardware.stop_hold_s``); returns (controller, safety, loggers of torque, F_hat, saturation,
    J^T fm, command)."""
    n, T, hardware = robot.n, config.T, config.hardware
    controller = builder.AddNamedSystem(f"controller_{name}", joint_controller(name, config, design, model, pd_gains))
    builder.Connect(state, controller.GetInputPort("state"))
    builder.Connect(reference.GetOutputPort("reference"), controller.GetInputPort("reference"))
    builder.Connect(reference.GetOutputPort("next_reference"), controller.GetInputPort("next_reference"))
    builder.Connect(interaction.GetOutputPort("generalized_force"), controller.GetInputPort("interaction_torque"))
    effort, rate = (robot.tau_limits, TORQUE_RATE_LIMIT_NM_S) if safety_limits is None else safety_limits
    limits = JointLimits.of_plant(robot.nominal_plant, hardware.position_limit_margin_rad,
                                  hardware.velocity_limit_fraction)
    safety = builder.AddNamedSystem("command_safety", CommandSafety(
        n, T, effort, hardware.status_timeout_s, model.gravity_torque, rate,
        hold=HoldRule(driver_damping(n), hardware.stop_hold_s), limits=limits))
    builder.Connect(controller.GetOutputPort("torque"), safety.GetInputPort("torque"))
    builder.Connect(status, safety.GetInputPort("status"))
    logs = [LogVectorOutput(controller.GetOutputPort(port), builder, T)
            for port in ("torque", "disturbance_estimate", "saturation_active")]
    logs.append(LogVectorOutput(interaction.GetOutputPort("generalized_force"), builder, T))
    logs.append(LogVectorOutput(safety.GetOutputPort("command"), builder, T))
    return controller, safety, logs


def build_lcm_controller(config: ScenarioConfig, robot: RobotModel, design, model: NominalModel, name: str,
                         lcm, pd_gains=None, include_lqr: bool = True, status_lcm=None) -> LcmControllerHandles:
    """The controller diagram of joint controller ``name`` (module docstring): commands on ``lcm`` (the
    robot's bus), statuses from ``status_lcm`` (default: a new ``memq://`` bus of its own, which the
    runner's ``StatusGate`` feeds)."""
    status_lcm = DrakeLcm("memq://") if status_lcm is None else status_lcm
    builder = DiagramBuilder()
    state, status, _ = add_status_path(builder, status_lcm, robot.n)
    handles = add_robot_cartesian_side(builder, config, robot, model, design, include_lqr)
    interaction = builder.AddNamedSystem("interaction_torque", PlantInteractionTorque(
        robot.nominal_plant, robot.end_effector_frame))
    builder.Connect(state, interaction.GetInputPort("state"))
    builder.Connect(add_measured_force(builder, config, handles.learned), interaction.GetInputPort("interaction_force"))
    controller, safety, logs = add_joint_side(builder, config, robot, design, model, name, pd_gains, state, status,
                                              handles.reference, interaction)
    add_stop_requests(builder, safety)
    command = add_command_publisher(builder, lcm, robot.n, safety.GetOutputPort("command"))
    tip_publisher, tip_force = _add_tip_force_publisher(builder, lcm, config, handles.learned)
    diagram = builder.Build()
    diagram.set_name(f"lcm_controller_{name}")
    return LcmControllerHandles(diagram, handles, controller, safety, (command, tip_publisher), *logs, lcm=lcm,
                                status_lcm=status_lcm, tip_force=tip_force)
