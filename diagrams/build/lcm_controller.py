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
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from drake import lcmt_panda_status
from pydrake.manipulation import PandaStatusReceiver
from pydrake.systems.framework import DiagramBuilder, TriggerType
from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem
from pydrake.systems.primitives import LogVectorOutput, Multiplexer, ZeroOrderHold

from diagrams.build.full import FullHandles
from diagrams.build.robot import add_measured_force, add_robot_cartesian_side
from diagrams.config import ScenarioConfig
from systems.dob import DobController, PdGravityController
from systems.nominal_model import NominalModel
from systems.panda_lcm import (COMMAND_CHANNEL, STATUS_CHANNEL, TIP_FORCE_CHANNEL, ForceTorque, PandaCommand,
                               PandaStatus, TipForceEncoder, TorqueCommandEncoder)
from systems.panda_safety import CommandSafety
from systems.robot import RobotModel
from systems.task_space import PlantInteractionTorque


@dataclass
class LcmControllerHandles:
    """The controller diagram and its handles: ``cartesian`` (the ``FullHandles`` of the Cartesian
    side, for ``collect_cartesian``), ``controller``, ``safety``; loggers (period T) of the
    controller's held torque, F_hat, saturation flags, J^T fe, the sent command and the stop."""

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
    """PANDA_STATUS -> PandaStatusReceiver -> [q; v]; returns (state port, Python status port)."""
    cpp = builder.AddNamedSystem("status_subscriber", LcmSubscriberSystem.Make(
        STATUS_CHANNEL, lcmt_panda_status, lcm, use_cpp_serializer=True))
    python = builder.AddNamedSystem("status_subscriber_py", LcmSubscriberSystem.Make(
        STATUS_CHANNEL, PandaStatus, lcm))
    receiver = builder.AddNamedSystem("status_receiver", PandaStatusReceiver(n))
    builder.Connect(cpp.get_output_port(), receiver.get_input_port())
    state = builder.AddNamedSystem("measured_state", Multiplexer([n, n]))
    builder.Connect(receiver.GetOutputPort("position_measured"), state.get_input_port(0))
    builder.Connect(receiver.GetOutputPort("velocity_measured"), state.get_input_port(1))
    return state.get_output_port(), python.get_output_port()


def _add_publishers(builder: DiagramBuilder, lcm, config: ScenarioConfig, n: int, command_port, learned,
                    clock_offset_s: float) -> tuple:
    """Command encoder and tip-force encoder with forced-only publishers."""
    encoder = builder.AddNamedSystem("command_encoder", TorqueCommandEncoder(n, clock_offset_s))
    builder.Connect(command_port, encoder.get_input_port())
    command = builder.AddNamedSystem("command_publisher", LcmPublisherSystem.Make(
        COMMAND_CHANNEL, PandaCommand, lcm, publish_triggers={TriggerType.kForced}))
    builder.Connect(encoder.get_output_port(), command.get_input_port())
    held = builder.AddNamedSystem("held_interaction_force", ZeroOrderHold(config.T, 3))
    builder.Connect(learned.impedance.GetOutputPort("interaction_force"), held.get_input_port())
    tip = builder.AddNamedSystem("tip_force_encoder", TipForceEncoder(clock_offset_s))
    builder.Connect(held.get_output_port(), tip.get_input_port())
    force = builder.AddNamedSystem("tip_force_publisher", LcmPublisherSystem.Make(
        TIP_FORCE_CHANNEL, ForceTorque, lcm, publish_triggers={TriggerType.kForced}))
    builder.Connect(tip.get_output_port(), force.get_input_port())
    return command, force


def build_lcm_controller(config: ScenarioConfig, robot: RobotModel, design, model: NominalModel, name: str,
                         lcm, pd_gains=None, include_lqr: bool = True, clock_offset_s: float = 0.0
                         ) -> LcmControllerHandles:
    """The controller diagram of joint controller ``name`` on ``lcm`` (module docstring)."""
    n, T = robot.n, config.T
    builder = DiagramBuilder()
    builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))
    state, status = _add_status_path(builder, lcm, n)
    handles = add_robot_cartesian_side(builder, config, robot, model, design, include_lqr)
    interaction = builder.AddNamedSystem("interaction_torque", PlantInteractionTorque(
        robot.nominal_plant, robot.end_effector_frame))
    builder.Connect(state, interaction.GetInputPort("state"))
    builder.Connect(add_measured_force(builder, config, handles.learned), interaction.GetInputPort("interaction_force"))
    controller = builder.AddNamedSystem(f"controller_{name}", joint_controller(name, config, design, model, pd_gains))
    builder.Connect(state, controller.GetInputPort("state"))
    builder.Connect(handles.reference.GetOutputPort("reference"), controller.GetInputPort("reference"))
    builder.Connect(handles.reference.GetOutputPort("next_reference"), controller.GetInputPort("next_reference"))
    builder.Connect(interaction.GetOutputPort("generalized_force"), controller.GetInputPort("interaction_torque"))
    safety = builder.AddNamedSystem("command_safety", CommandSafety(
        n, T, robot.tau_limits, config.hardware.status_timeout_s, model.gravity_torque))
    builder.Connect(controller.GetOutputPort("torque"), safety.GetInputPort("torque"))
    builder.Connect(status, safety.GetInputPort("status"))
    publishers = _add_publishers(builder, lcm, config, n, safety.GetOutputPort("command"), handles.learned,
                                 clock_offset_s)
    logs = [LogVectorOutput(controller.GetOutputPort(port), builder, T)
            for port in ("torque", "disturbance_estimate", "saturation_active")]
    logs.append(LogVectorOutput(interaction.GetOutputPort("generalized_force"), builder, T))
    logs.append(LogVectorOutput(safety.GetOutputPort("command"), builder, T))
    diagram = builder.Build()
    diagram.set_name(f"lcm_controller_{name}")
    return LcmControllerHandles(diagram, handles, controller, safety, publishers, *logs)
