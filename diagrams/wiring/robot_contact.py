"""Contact mode on any arm of ``systems.robot`` (the Panda by default) at physical scale.

Data flow of one tick k per loop (docs/contact.md "Robots at physical scale")::

    true plant state --> ContactMedium (Kelvin-Voigt per learned axis at the contact frame, eq. 69's
                         damping; J^T f on the plant at every integrator stage) + d(t)
    encoders + nominal FK --> x(k) per learned axis ------------------------+
    force source: "sensor" (sample average + noise, bias, dropouts) or      |
      "joint_torque" (pinv(J^T)(tau_model - tau_J), nominal model) -> fm ----+--> PositionLearner
    exosystem sigma(k) (one row per learned axis) -------------------------+      | xr(k+1)
    selection (unlearned axes hold the set point) -> DifferentialIkReference (null-space posture)
      -> DobController (+ J^T fm fed forward) -> torque (held) -> true plant

The oracle twin (``contact.include_oracle``) runs the frozen-time oracle policy with the learner's
exploration on its own plant, medium and force source. The DOB design (sector certificate for 7
joints) and the nominal model are the caller's (``diagrams.run.robot_run.design_robot_controller``,
``systems.nominal_model.nominal_model_from_robot``), as in the robot cascade. Entry points:
:func:`robot_contact_scenario` (the physical-scale defaults under the caller's overrides) and
:func:`build_robot_contact_diagram`.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Adder, LogVectorOutput, MatrixGain, VectorLogSink

from diagrams.wiring.contact import add_contact_reference, add_feedforward_force
from diagrams.wiring.full import JointLoop, wire_joint_loop
from diagrams.wiring.robot import add_robot_disturbance
from diagrams.config import PHYSICAL_CONTACT_DEFAULTS, ScenarioConfig, config_from_dict
from systems.contact_medium import ContactMedium, axis_indices, frame_by_name
from systems.dob import DobController
from systems.exosystem import ExosystemConfig, ReferenceExosystem
from systems.force_estimate import JointTorqueForceEstimate
from systems.position_learner import FixedPositionPolicy, OraclePositionPolicy, PositionLearner, position_policy
from systems.robot import RobotModel, build_robot_plant
from systems.sample_stream import StreamedSamples
from systems.sensors import AveragingForceSensor
from systems.task_space import DifferentialIkReference, PlantInteractionTorque

POLICIES = ("learned", "oracle")
DEFAULT_FORCE_SOURCE = "joint_torque"      # the Panda's way (docs/contact.md)


def robot_contact_scenario(preset: str = "panda", duration: float = 251.4, seed: int = 0,
                           overrides: dict | None = None) -> ScenarioConfig:
    """A robot contact scenario: ``PHYSICAL_CONTACT_DEFAULTS`` (medium, weights, set point, force
    source and noise) on a 3-axis robot scenario, then ``overrides`` (nested as JSON; explicit
    values win). ``contact.axes`` selects the learned axes; sigma0 keeps one row per world axis."""
    data = {"duration": duration, "robot": {"preset": preset}, "exploration": {"seed": seed},
            "environment": {"x0": [0.0, 0.0, 0.0]}, "exosystem": PHYSICAL_CONTACT_DEFAULTS["exosystem"]}
    config = config_from_dict(ScenarioConfig, data)
    config = config_from_dict(ScenarioConfig, PHYSICAL_CONTACT_DEFAULTS, base=config)
    config = config_from_dict(ScenarioConfig, overrides, base=config) if overrides else config
    explicit = isinstance((overrides or {}).get("contact"), dict) and "calibration_duration" in overrides["contact"]
    return config if explicit else with_period_calibration(config)


def with_period_calibration(config: ScenarioConfig) -> ScenarioConfig:
    """``config`` whose ``contact.calibration_duration`` [s] is one period of eq. 69's damping,
    2 pi T / Ce_rate (125.7 s at the paper's rate 5e-4 rad/sample and T = 0.01 s): the calibration
    episode covers every damping of the run (issue 17, item 4). Other profiles: unchanged."""
    environment = config.environment
    if environment.kind != "sinusoid" or environment.Ce_rate <= 0 or environment.Ce_amplitude == 0:
        return config
    period = 2.0 * np.pi * config.T / environment.Ce_rate
    return replace(config, contact=replace(config.contact, calibration_duration=float(period)))


@dataclass
class RobotContactLoop:
    """Handles of one loop (policy, plant, medium, force source, joint loop) and its loggers (period T)."""

    name: str
    policy: PositionLearner | FixedPositionPolicy | OraclePositionPolicy
    medium: ContactMedium
    force_source: object
    joint: JointLoop
    penetration_log: VectorLogSink        # true x(kT) per learned axis
    average_force_log: VectorLogSink      # at kT: true force averaged over [(k-1)T, kT] per learned axis
    measured_force_log: VectorLogSink     # at kT: the force source's reading of the same interval
    reference_log: VectorLogSink          # xr(k)
    next_reference_log: VectorLogSink     # xr(k+1)
    gain_log: VectorLogSink               # K(k)
    exploration_log: VectorLogSink        # e(k)
    parameters_log: VectorLogSink         # Ce(k)..., Ke(k)...
    joint_reference_log: VectorLogSink    # q_bar_r(k) [q; qdot]


@dataclass
class RobotContactHandles:
    axes: tuple
    frame: str
    p_rest: np.ndarray
    sigma_log: VectorLogSink
    loops: dict[str, RobotContactLoop] = field(default_factory=dict)
    exploration_stream: StreamedSamples | None = None   # the twin alone: the learned loop's e(k), streamed in


def axis_exosystem(config: ScenarioConfig, index: np.ndarray) -> ExosystemConfig:
    """The scenario's exosystem with the rows of the learned axes."""
    exosystem = config.exosystem
    sigma0 = np.atleast_2d(np.asarray(exosystem.sigma0, dtype=float))
    if sigma0.shape[0] != 3:
        raise ValueError(f"exosystem.sigma0: a robot contact scenario needs one row per world axis (3), "
                         f"got {sigma0.shape[0]}")
    return replace(exosystem, sigma0=tuple(tuple(row) for row in sigma0[index]))


def _add_force_source(builder, config: ScenarioConfig, robot: RobotModel, name: str, source: str, plant, medium,
                      controller, frame: str, axes: tuple):
    """(block, axis reading port (n_a), world reading port (3), true average port (n_a))."""
    faults, n_a = config.faults, len(axes)
    truth = builder.AddNamedSystem(f"true_average_force_{name}", AveragingForceSensor(n_a, config.T))
    builder.Connect(medium.GetOutputPort("axis_force"), truth.GetInputPort("force"))
    if source == "sensor":
        block = builder.AddNamedSystem(f"force_sensor_{name}", AveragingForceSensor(
            n_a, config.T, faults.force_noise_std, config.contact.force_bias_N, faults.force_dropout_probability,
            faults.seed))
        builder.Connect(medium.GetOutputPort("axis_force"), block.GetInputPort("force"))
        world = builder.AddNamedSystem(f"measured_force_world_{name}", MatrixGain(np.eye(3)[:, axis_indices(axes)]))
        builder.Connect(block.GetOutputPort("measured_force"), world.get_input_port())
        return block, block.GetOutputPort("measured_force"), world.get_output_port(), truth.GetOutputPort(
            "average_force")
    block = builder.AddNamedSystem(f"joint_torque_estimate_{name}", JointTorqueForceEstimate(
        robot.nominal_plant, frame, config.T, faults.joint_torque_noise_std, faults.seed, axes=axes))
    builder.Connect(plant.get_state_output_port(), block.GetInputPort("state"))
    builder.Connect(plant.get_generalized_acceleration_output_port(), block.GetInputPort("acceleration"))
    builder.Connect(controller.GetOutputPort("torque"), block.GetInputPort("joint_torque"))
    return block, block.GetOutputPort("axis_force"), block.GetOutputPort("measured_force"), truth.GetOutputPort(
        "average_force")


def contact_plant(robot: RobotModel, frame: str, p_rest: np.ndarray, profile, axes: tuple):
    """The true plant of one loop (finalized). The medium is not part of it (the block
    :class:`systems.contact_medium.ContactMedium` applies J^T f); the benchmark's floor builds the
    plant with a Drake force element in its place (``diagrams.studies.benchmark_floors``)."""
    return build_robot_plant(robot.config, true_plant=True)[0]


def _add_loop(builder, config: ScenarioConfig, robot: RobotModel, name: str, controller, exosystem, exo_config,
              disturbance, frame: str, p_rest: np.ndarray, axes: tuple, source: str) -> RobotContactLoop:
    T, n, n_a = config.T, robot.n, len(axes)
    contact, learner = config.contact, config.learner
    profile = config.environment.profile()
    plant = builder.AddNamedSystem(f"plant_{name}", contact_plant(robot, frame, p_rest, profile, axes))
    plant.SetDefaultPositions(robot.q0)
    medium = builder.AddNamedSystem(f"medium_{name}", ContactMedium(plant, frame, p_rest, profile, T, axes))
    measurement = builder.AddNamedSystem(f"tip_measurement_{name}",
                                         ContactMedium(robot.nominal_plant, frame, p_rest, profile, T, axes))
    controller = builder.AddNamedSystem(f"controller_{name}", controller)
    block, axis_reading, world_reading, truth = _add_force_source(builder, config, robot, name, source, plant, medium,
                                                                  controller, frame, axes)
    policy = builder.AddNamedSystem(f"policy_{name}", position_policy(name, exo_config, contact, T, learner,
                                                                       np.zeros(n_a)))
    selection = builder.AddNamedSystem(f"reference_world_{name}", MatrixGain(np.eye(3)[:, axis_indices(axes)]))
    reference = builder.AddNamedSystem(f"joint_reference_{name}", DifferentialIkReference(
        robot.nominal_plant, frame, robot.q0, p_rest, T))
    interaction = builder.AddNamedSystem(f"interaction_torque_{name}", PlantInteractionTorque(robot.nominal_plant,
                                                                                              frame))
    total = builder.AddNamedSystem(f"applied_torque_{name}", Adder(2, n))
    state = plant.get_state_output_port()
    for system in (medium, measurement):
        builder.Connect(state, system.GetInputPort("state"))
    builder.Connect(medium.GetOutputPort("generalized_force"), total.get_input_port(0))
    builder.Connect(disturbance.get_output_port(0), total.get_input_port(1))
    builder.Connect(measurement.GetOutputPort("penetration"), policy.GetInputPort("position"))
    builder.Connect(exosystem.GetOutputPort("sigma"), policy.GetInputPort("sigma"))
    if name == "learned":
        builder.Connect(axis_reading, policy.GetInputPort("measured_force"))
    else:
        builder.Connect(medium.GetOutputPort("parameters"), policy.GetInputPort("parameters"))
    _, next_reference = add_contact_reference(builder, contact, T, policy, np.zeros(n_a), f"reference_smoother_{name}")
    builder.Connect(next_reference, selection.get_input_port())
    builder.Connect(selection.get_output_port(), reference.GetInputPort("next_position"))
    feedforward = add_feedforward_force(builder, contact, T, world_reading, 3, f"feedforward_filter_{name}")
    # the joint loop: the shared wiring; the medium's J^T f + d(t) on the generalised-force port
    joint = wire_joint_loop(builder, T, name, plant, controller, interaction, None, reference, feedforward, None,
                            total)

    def log(port):
        return LogVectorOutput(port, builder, T)

    return RobotContactLoop(
        name=name, policy=policy, medium=medium, force_source=block, joint=joint,
        penetration_log=log(medium.GetOutputPort("penetration")), average_force_log=log(truth),
        measured_force_log=log(axis_reading), reference_log=log(policy.GetOutputPort("reference")),
        next_reference_log=log(policy.GetOutputPort("next_reference")), gain_log=log(policy.GetOutputPort("gain")),
        exploration_log=log(policy.GetOutputPort("exploration")),
        parameters_log=log(medium.GetOutputPort("parameters")),
        joint_reference_log=log(reference.GetOutputPort("reference")))


def build_robot_contact_diagram(config: ScenarioConfig, robot: RobotModel, design, model,
                                include_oracle: bool | None = None, controller_factory=None, twin_alone: bool = False
                                ) -> tuple[Diagram, RobotContactHandles]:
    """The robot contact diagram: the learned loop (+ the oracle twin when ``include_oracle``,
    default ``contact.include_oracle``), each on its own true plant, sharing the exosystem and d(t).

    ``design``, ``model``: the DOB design and nominal model (``DobController.from_design``);
    ``controller_factory()`` overrides the controller block per loop (e.g. PD). ``contact.frame``
    (default the robot's end effector), ``contact.axes``, ``contact.force_source`` (default
    ``"joint_torque"``) select the medium and the reading; the medium's rest point is the frame's
    position at q0 (nominal model).

    ``twin_alone``: the oracle twin without the learned loop, its exploration input played by a
    :class:`systems.sample_stream.StreamedSamples` (``handles.exploration_stream``) that the caller
    feeds with the learned loop's e(k) (``diagrams.run.contact_twin``: the twin in its own process).
    """
    contact = config.contact
    contact.check_sample_period(config.T)
    frame = contact.frame or robot.end_effector_frame
    frame_by_name(robot.nominal_plant, frame)
    frame_by_name(robot.true_plant, frame)
    axes, index = contact.axes, axis_indices(contact.axes)
    source = contact.force_source or DEFAULT_FORCE_SOURCE
    include_oracle = contact.include_oracle if include_oracle is None else bool(include_oracle)
    names = POLICIES[1:] if twin_alone else POLICIES if include_oracle else POLICIES[:1]
    exo_config = axis_exosystem(config, index)
    p_rest = np.asarray(robot.nominal_plant.GetFrameByName(frame).CalcPoseInWorld(
        _positions_context(robot)).translation(), dtype=float)
    builder = DiagramBuilder()
    exosystem = builder.AddNamedSystem("exosystem", ReferenceExosystem(exo_config, config.T))
    handles = RobotContactHandles(axes=axes, frame=frame, p_rest=p_rest,
                                  sigma_log=LogVectorOutput(exosystem.GetOutputPort("sigma"), builder, config.T))
    disturbance = add_robot_disturbance(builder, robot)
    for name in names:
        block = controller_factory() if controller_factory is not None else DobController.from_design(
            design, model, T=config.T)
        handles.loops[name] = _add_loop(builder, config, robot, name, block, exosystem, exo_config, disturbance,
                                        frame, p_rest, axes, source)
    if twin_alone:
        handles.exploration_stream = builder.AddNamedSystem("learned_exploration", StreamedSamples(len(axes), config.T))
        exploration = handles.exploration_stream.get_output_port()
    else:
        exploration = handles.loops["learned"].policy.GetOutputPort("exploration")
    if "oracle" in names:
        builder.Connect(exploration, handles.loops["oracle"].policy.GetInputPort("exploration"))
    diagram = builder.Build()
    diagram.set_name(f"contact_mode_{robot.config.preset}" + ("_oracle_twin" if twin_alone else ""))
    return diagram, handles


def _positions_context(robot: RobotModel):
    context = robot.nominal_plant.CreateDefaultContext()
    robot.nominal_plant.SetPositions(context, robot.q0)
    return context


__all__ = ["DEFAULT_FORCE_SOURCE", "POLICIES", "RobotContactHandles", "RobotContactLoop", "axis_exosystem",
           "build_robot_contact_diagram", "contact_plant", "robot_contact_scenario", "with_period_calibration"]
