"""Contact mode diagram: the arm touches the environment, the learner learns from measured force and motion.

Data flow of one tick k (docs/theory.md §10; compare the paper's cascade in ``diagrams/wiring/full.py``)::

    plant state --(encoders, nominal FK)--> x(k) ----------------------+
    sensor: average of the true force over [(k-1)T, kT] --> fm(k-1) --+--> PositionLearner
    exosystem sigma(k) ------------------------------------------------+      |
                                              xr(k), xr(k+1) = K eta(k) + e(k), rate-limited
                                                                              v
    JointReference (IK) -> q_bar_r(k), q_bar_r(k+1) -> DOB controller (+ J^T fm fed forward) -> torque
    continuous MultibodyPlant <- J^T f of the Kelvin-Voigt contact (every integrator stage) + d(t)

Nothing commands a force: the environment pushes back on the tip as a force of the plant. The
joint-loop pieces (nominal model, LMI design, DOB controller, joint reference, disturbance torque)
are those of the cascade. A twin loop (``contact.include_oracle``) runs the oracle policy with the
same exploration on its own copy of the plant, for the cost comparison.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Adder, LogVectorOutput, VectorLogSink

from diagrams.wiring.cartesian import add_exosystem
from diagrams.config import ScenarioConfig
from diagrams.wiring.full import JointLoop, add_joint_disturbance
from systems.arm import add_arm_to_builder, build_arm_plant
from systems.contact_environment import ContactEnvironment
from systems.contact_learning import ContactConfig
from systems.dob import DobController, PdGravityController
from systems.position_learner import FixedPositionPolicy, OraclePositionPolicy, PositionLearner, learned_position_policy
from systems.force_filter import force_feedforward_filter
from systems.reference import InteractionTorque, JointReference, ReferenceSmoother
from systems.sensors import AveragingForceSensor

POLICIES = ("learned", "oracle")


@dataclass
class ContactLoop:
    """Handles of one contact loop (policy block, its plant and joint loop) and its loggers."""

    name: str
    policy: PositionLearner | FixedPositionPolicy | OraclePositionPolicy
    environment: ContactEnvironment
    sensor: AveragingForceSensor
    joint: JointLoop
    penetration_log: VectorLogSink       # true x(kT) (true arm)
    average_force_log: VectorLogSink     # at kT: true force averaged over [(k-1)T, kT]
    measured_force_log: VectorLogSink    # at kT: the sensor's reading of the same interval
    reference_log: VectorLogSink         # xr(k)
    next_reference_log: VectorLogSink    # xr(k+1)
    gain_log: VectorLogSink              # K(k) (greedy, without exploration)
    exploration_log: VectorLogSink       # e(k)
    parameters_log: VectorLogSink        # Ce(k)..., Ke(k)...
    joint_reference_log: VectorLogSink   # q_bar_r(k)
    scene_graph: object = None


@dataclass
class ContactHandles:
    sigma_log: VectorLogSink
    loops: dict[str, ContactLoop] = field(default_factory=dict)
    scene_graph: object = None


def add_contact_reference(builder: DiagramBuilder, contact: ContactConfig, T: float, policy, x0,
                          name: str = "reference_smoother"):
    """(position, next_position) ports of the task reference the IK follows: the policy's ``reference``,
    ``next_reference``, or those through ``contact.reference_filter_hz``'s smoother
    (``systems.reference.ReferenceSmoother`` at period ``T`` [s], starting at the policy's initial
    reference ``x0``, added as ``name``). One wiring for the two-link arm, URDF arms and the LCM controller."""
    cutoff = contact.reference_filter_hz
    if cutoff is None:
        return policy.GetOutputPort("reference"), policy.GetOutputPort("next_reference")
    smoother = builder.AddNamedSystem(name, ReferenceSmoother(cutoff, T, x0))
    builder.Connect(policy.GetOutputPort("next_reference"), smoother.GetInputPort("next_position"))
    return smoother.GetOutputPort("position"), smoother.GetOutputPort("next_position")


def add_feedforward_force(builder: DiagramBuilder, contact: ContactConfig, T: float, reading, size: int,
                          name: str = "feedforward_filter"):
    """The force [N] (``size``) fed forward to the joint controller: ``reading`` itself, or through
    ``contact.feedforward_filter_hz``'s low-pass (``systems.force_filter`` at period ``T`` [s], added as
    ``name``). One wiring for the two-link arm, URDF arms and the LCM controller."""
    cutoff = contact.feedforward_filter_hz
    if cutoff is None:
        return reading
    block = builder.AddNamedSystem(name, force_feedforward_filter(cutoff, T, size))
    builder.Connect(reading, block.get_input_port())
    return block.get_output_port()


def _add_loop(builder: DiagramBuilder, config: ScenarioConfig, contact: ContactConfig, name: str, controller,
              exosystem, disturbance, visual: bool) -> ContactLoop:
    T, p_rest = config.T, config.p_rest
    profile = config.environment.profile()
    if visual:
        plant, scene_graph = add_arm_to_builder(builder, config.arm, 0.0)
        plant.set_name(f"plant_{name}")
    else:
        plant, scene_graph = builder.AddNamedSystem(f"plant_{name}", build_arm_plant(config.arm, 0.0)), None
    plant.SetDefaultPositions(np.asarray(config.arm.q0, dtype=float))
    # the physics (true arm's kinematics) and the measurement (encoders + the nominal arm's FK)
    environment = builder.AddNamedSystem(f"contact_{name}", ContactEnvironment(profile, T, p_rest, config.arm.lengths))
    measurement = builder.AddNamedSystem(f"tip_measurement_{name}",
                                         ContactEnvironment(profile, T, p_rest, config.nominal_arm.lengths))
    faults = config.faults
    sensor = builder.AddNamedSystem(f"force_sensor_{name}", AveragingForceSensor(
        2, T, faults.force_noise_std, contact.force_bias_N, faults.force_dropout_probability, faults.seed))
    learner = config.learner
    if name == "learned":      # the block of learner.method (a constant policy for "fixed")
        block = learned_position_policy(config.exosystem, contact, T, learner, config.environment.x0)
    else:
        block = OraclePositionPolicy(config.exosystem, contact, T, learner.gamma, learner.S, learner.R,
                                     config.environment.x0)
    policy = builder.AddNamedSystem(f"policy_{name}", block)
    reference = builder.AddNamedSystem(f"joint_reference_{name}", JointReference(
        p_rest, config.nominal_arm.lengths, config.nominal_arm.q0, T))
    controller = builder.AddNamedSystem(f"controller_{name}", controller)
    interaction = builder.AddNamedSystem(f"interaction_torque_{name}", InteractionTorque(config.nominal_arm.lengths))
    total = builder.AddNamedSystem(f"applied_torque_{name}", Adder(2, config.arm.n_joints))

    state = plant.get_state_output_port()
    for block in (environment, measurement):
        builder.Connect(state, block.GetInputPort("state"))
    builder.Connect(environment.GetOutputPort("force"), sensor.GetInputPort("force"))
    builder.Connect(environment.GetOutputPort("generalized_force"), total.get_input_port(0))
    builder.Connect(disturbance.get_output_port(0), total.get_input_port(1))
    builder.Connect(total.get_output_port(0), plant.get_applied_generalized_force_input_port())
    builder.Connect(measurement.GetOutputPort("penetration"), policy.GetInputPort("position"))
    builder.Connect(exosystem.GetOutputPort("sigma"), policy.GetInputPort("sigma"))
    if name == "learned":
        builder.Connect(sensor.GetOutputPort("measured_force"), policy.GetInputPort("measured_force"))
    else:
        builder.Connect(environment.GetOutputPort("parameters"), policy.GetInputPort("parameters"))
    position, next_position = add_contact_reference(builder, contact, T, policy, config.environment.x0,
                                                    f"reference_smoother_{name}")
    builder.Connect(position, reference.GetInputPort("position"))
    builder.Connect(next_position, reference.GetInputPort("next_position"))
    builder.Connect(state, interaction.GetInputPort("state"))
    builder.Connect(add_feedforward_force(builder, contact, T, sensor.GetOutputPort("measured_force"), 2,
                                          f"feedforward_filter_{name}"), interaction.GetInputPort("interaction_force"))
    builder.Connect(state, controller.GetInputPort("state"))
    builder.Connect(reference.GetOutputPort("reference"), controller.GetInputPort("reference"))
    builder.Connect(reference.GetOutputPort("next_reference"), controller.GetInputPort("next_reference"))
    builder.Connect(interaction.GetOutputPort("generalized_force"), controller.GetInputPort("interaction_torque"))
    builder.Connect(controller.GetOutputPort("torque"), plant.get_actuation_input_port())

    def log(port):
        return LogVectorOutput(port, builder, T)

    joint = JointLoop(name=name, plant=plant, controller=controller, interaction=interaction,
                      state_log=log(state), torque_log=log(controller.GetOutputPort("torque")),
                      disturbance_estimate_log=log(controller.GetOutputPort("disturbance_estimate")),
                      saturation_log=log(controller.GetOutputPort("saturation_active")),
                      interaction_log=log(interaction.GetOutputPort("generalized_force")))
    loop = ContactLoop(
        name=name, policy=policy, environment=environment, sensor=sensor, joint=joint,
        penetration_log=log(environment.GetOutputPort("penetration")),
        average_force_log=log(sensor.GetOutputPort("average_force")),
        measured_force_log=log(sensor.GetOutputPort("measured_force")),
        reference_log=log(policy.GetOutputPort("reference")),
        next_reference_log=log(policy.GetOutputPort("next_reference")),
        gain_log=log(policy.GetOutputPort("gain")), exploration_log=log(policy.GetOutputPort("exploration")),
        parameters_log=log(environment.GetOutputPort("parameters")),
        joint_reference_log=log(reference.GetOutputPort("reference")))
    loop.scene_graph = scene_graph
    return loop


def build_contact_diagram(config: ScenarioConfig, contact: ContactConfig, design, model, controller: str = "dob",
                          include_oracle: bool | None = None) -> tuple[Diagram, ContactHandles]:
    """The contact diagram: the learned loop (+ the oracle twin when ``include_oracle``, default
    ``contact.include_oracle``), each on its own true plant, sharing the exosystem and d(t).

    ``controller``: ``"dob"`` (gains from ``design``, model ``model``; see
    :func:`diagrams.wiring.full.design_controller`) or ``"pd"`` (PD + nominal gravity; ``design`` unused).
    """
    if config.arm.n_joints != 2 or len(config.environment.x0) != 2:
        raise ValueError("contact mode needs the planar 2-link arm with two environment axes, got "
                         f"{config.arm.n_joints} joints and {len(config.environment.x0)} axes")
    if controller not in ("dob", "pd"):
        raise ValueError(f"controller must be 'dob' or 'pd', got {controller!r}")
    contact.check_sample_period(config.T)
    include_oracle = contact.include_oracle if include_oracle is None else bool(include_oracle)
    builder = DiagramBuilder()
    exosystem, sigma_log = add_exosystem(builder, config)
    disturbance = add_joint_disturbance(builder, config)
    handles = ContactHandles(sigma_log)
    for index, name in enumerate(POLICIES if include_oracle else POLICIES[:1]):
        if controller == "pd":
            block = PdGravityController(model.gravity_torque, config.T, config.pd.Kp, config.pd.Kd)
        else:
            block = DobController.from_design(design, model, T=config.T)
        loop = _add_loop(builder, config, contact, name, block, exosystem, disturbance, visual=(index == 0))
        handles.loops[name] = loop
        if loop.scene_graph is not None:
            handles.scene_graph = loop.scene_graph
    if include_oracle:
        builder.Connect(handles.loops["learned"].policy.GetOutputPort("exploration"),
                        handles.loops["oracle"].policy.GetInputPort("exploration"))
    diagram = builder.Build()
    diagram.set_name("contact_mode")
    return diagram, handles
