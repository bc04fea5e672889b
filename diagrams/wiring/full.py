"""The full cascade: Cartesian impedance learning -> joint reference -> DOB -> continuous arm.

Data flow of one tick k (docs/theory.md §8): environment x(k) -> Q-learning fe(k) -> environment x(k+1)
(feedthrough) -> IK -> q_bar_r(k), q_bar_r(k+1) -> DOB controller (reads the plant state at kT)
-> torque held on [kT, (k+1)T) -> continuous MultibodyPlant (true parameters, RK3 with max step
T), which also receives tau_e = J(q)^T fe plus an external disturbance torque d(t) on its
applied-generalized-force port.

Baselines live in the same builder, each with its own copy of the true plant, all driven by the
same learned reference: ``no_dob`` (the same controller with F_hat = 0) and ``pd`` (PD + nominal
gravity + interaction feed-forward).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (Adder, ConstantVectorSource, LogVectorOutput, Sine, VectorLogSink,
                                        ZeroOrderHold)

from diagrams.wiring.cartesian import CartesianLoop, add_cartesian_loop, add_exosystem
from diagrams.config import ScenarioConfig
from systems.arm import UnreachableError, add_arm_to_builder, build_arm_plant
from systems.dob import DobController, DobGains, PdGravityController
from systems.exosystem import ReferenceExosystem
from systems.linalg import spectral_radius
from systems.lmi import DobDesign, default_disturbance_model, design_dob_gains
from systems.nominal_model import NominalModel, nominal_model_from_arm
from systems.reference import InteractionTorque, JointReference, ReferenceSmoother, TipSpatialForce
from systems.sampling import GuardedHold
from systems.sensors import ForceSensor
from systems.nominal_model import paper_preset

CONTROLLERS = ("dob", "no_dob", "pd")


@dataclass
class JointLoop:
    """Handles of one joint-space loop (controller + its own true plant) and its loggers."""

    name: str
    plant: MultibodyPlant
    controller: DobController | PdGravityController
    interaction: InteractionTorque
    state_log: VectorLogSink
    torque_log: VectorLogSink
    disturbance_estimate_log: VectorLogSink
    saturation_log: VectorLogSink
    interaction_log: VectorLogSink


@dataclass
class FullHandles:
    exosystem: ReferenceExosystem
    sigma_log: VectorLogSink
    learned: CartesianLoop
    lqr: CartesianLoop | None
    reference: JointReference
    reference_log: VectorLogSink
    loops: dict[str, JointLoop] = field(default_factory=dict)
    scene_graph: object = None
    nominal: NominalModel | None = None
    design: DobDesign | None = None
    next_reference_log: VectorLogSink | None = None   # q_bar_r(k+1) held (for a replay of this run)
    next_reference_sample: GuardedHold | ZeroOrderHold | None = None


def nominal_model(config: ScenarioConfig) -> NominalModel:
    """The controller's model: ZOH of the nominal arm, linearised at q(0) (docs/theory.md §6, eq. 43)."""
    return nominal_model_from_arm(config.nominal_arm, config.T, config.nominal_arm.q0)


@dataclass(frozen=True, eq=False)
class PresetGains(DobGains):
    """Gains run as given, without LMI design or certificate (``dob.preset = "paper"``). Has the
    attributes :meth:`DobController.from_design` reads; ``bound`` is None (nothing is certified)."""

    tau_max: np.ndarray
    name: str = "paper preset (Section 6, as printed)"
    bound: None = None
    wbar: None = None
    dbar: None = None

    def to_json_dict(self) -> dict:
        """The gains as run (nested lists), for ``dob_design.json``; nothing certified."""
        matrices = {key: np.asarray(getattr(self, key), dtype=float).tolist()
                    for key in ("Phi", "Gamma", "Wf", "Uf", "K1", "K2", "K3", "V1", "V2", "tau_max")}
        return {**matrices, "bound": None, "certified": False, "name": self.name}

    def summary(self) -> dict:
        observer = self.Wf + self.K3 @ self.Uf
        closed = self.Phi + self.Gamma @ self.K1
        return {"preset": self.name, "certified": False,
                "observer_spectral_radius": spectral_radius(observer),
                "model_closed_loop_spectral_radius": spectral_radius(closed)}


def paper_controller(config: ScenarioConfig) -> tuple[PresetGains, NominalModel]:
    """The paper's printed DOB data (``systems.nominal_model.paper_preset``): its model (Phi_hat =
    0.1 I4, Gamma_hat = [I2; I2], constant G_hat) and gains K1, K2, K3 with Wf, Uf = I4, saturated
    at ``config.dob.tau_max``. No LMI: K1 is not stabilising even on its own model (erratum E9)."""
    preset = paper_preset()
    if abs(preset.T - config.T) > 1e-12:
        raise ValueError(f"dob.preset 'paper' is printed for T = {preset.T:g} s, got T = {config.T:g}")
    tau_max = np.broadcast_to(np.asarray(config.dob.tau_max, float), (config.arm.n_joints,)).copy()
    gains = PresetGains(K1=preset.K1, K2=preset.K2, K3=preset.K3, V1=preset.V1, V2=preset.V2, Wf=preset.Wf,
                        Uf=preset.Uf, Phi=preset.Phi, Gamma=preset.Gamma, tau_max=tau_max)
    return gains, preset.model


def design_controller(config: ScenarioConfig, model: NominalModel, wbar: float, dbar: float) -> DobDesign:
    """Certified LMI design of K1, V1 (K3 by pole placement) for the scenario's disturbance model."""
    Wf, Uf, K2, V2, K3 = default_disturbance_model(model.Gamma, config.dob.observer_pole)
    return design_dob_gains(model.Phi, model.Gamma, Wf, Uf, K2, V2, tau_max=config.dob.tau_max,
                            wbar=wbar, dbar=dbar, solver=config.dob.solver, K3=K3)


def add_joint_disturbance(builder: DiagramBuilder, config: ScenarioConfig):
    """d(t) = offset + amplitude sin(2 pi f t), from Drake's own sources (no Python in the loop)."""
    d = config.disturbance
    n = len(d.offset)
    sine = builder.AddNamedSystem("disturbance_sine", Sine(np.asarray(d.amplitude, float),
                                                           np.full(n, 2.0 * np.pi * d.frequency_hz),
                                                           np.zeros(n)))
    offset = builder.AddNamedSystem("disturbance_offset", ConstantVectorSource(np.asarray(d.offset, float)))
    total = builder.AddNamedSystem("disturbance_torque", Adder(2, n))
    builder.Connect(sine.get_output_port(0), total.get_input_port(0))
    builder.Connect(offset.get_output_port(), total.get_input_port(1))
    return total


def wire_joint_loop(builder: DiagramBuilder, T: float, name: str, plant, controller, interaction, tip_force,
                    reference, measured_force, held_force, disturbance) -> JointLoop:
    """Connect one joint loop whose blocks are already in ``builder`` and add its loggers (period
    ``T``): the controller reads the plant state, the joint reference (q_bar_r(k), q_bar_r(k+1)) and
    ``interaction`` (J(q(kT))^T of the measured force); the plant gets the held torque, the held force
    at its tip through ``tip_force`` (Drake's spatial-force port: J(q(t))^T fe at every integrator
    stage) and the disturbance torque on its generalised-force port. Every robot uses this wiring.
    ``tip_force`` None (contact mode: the medium's J^T f comes in with ``disturbance``, the sum of the
    medium's and d(t)'s generalised forces): no spatial force, ``held_force`` unused."""
    builder.Connect(plant.get_state_output_port(), interaction.GetInputPort("state"))
    builder.Connect(measured_force, interaction.GetInputPort("interaction_force"))
    if tip_force is not None:
        if not builder.IsConnectedOrExported(tip_force.GetInputPort("interaction_force")):   # shared by loops
            builder.Connect(held_force.get_output_port(), tip_force.GetInputPort("interaction_force"))
        builder.Connect(tip_force.GetOutputPort("spatial_forces"), plant.get_applied_spatial_force_input_port())
    builder.Connect(disturbance.get_output_port(0), plant.get_applied_generalized_force_input_port())
    builder.Connect(plant.get_state_output_port(), controller.GetInputPort("state"))
    builder.Connect(reference.GetOutputPort("reference"), controller.GetInputPort("reference"))
    builder.Connect(reference.GetOutputPort("next_reference"), controller.GetInputPort("next_reference"))
    builder.Connect(interaction.GetOutputPort("generalized_force"), controller.GetInputPort("interaction_torque"))
    builder.Connect(controller.GetOutputPort("torque"), plant.get_actuation_input_port())
    return JointLoop(
        name=name, plant=plant, controller=controller, interaction=interaction,
        state_log=LogVectorOutput(plant.get_state_output_port(), builder, T),
        torque_log=LogVectorOutput(controller.GetOutputPort("torque"), builder, T),
        disturbance_estimate_log=LogVectorOutput(controller.GetOutputPort("disturbance_estimate"), builder, T),
        saturation_log=LogVectorOutput(controller.GetOutputPort("saturation_active"), builder, T),
        interaction_log=LogVectorOutput(interaction.GetOutputPort("generalized_force"), builder, T),
    )


def _add_joint_loop(builder: DiagramBuilder, config: ScenarioConfig, name: str, controller,
                    reference: JointReference, measured_force, held_force, disturbance, visual: bool,
                    tip_force: TipSpatialForce | None = None):
    """One loop; ``tip_force``: a tip-force block to share (used when it matches this plant's tip)."""
    T = config.T
    if visual:
        plant, scene_graph = add_arm_to_builder(builder, config.arm, 0.0)
        plant.set_name(f"plant_{name}")
    else:
        plant = builder.AddNamedSystem(f"plant_{name}", build_arm_plant(config.arm, 0.0))
        scene_graph = None
    plant.SetDefaultPositions(np.asarray(config.arm.q0, dtype=float))   # q(0), at rest
    controller = builder.AddNamedSystem(f"controller_{name}", controller)
    # tau_e = J(q)^T fe twice, equal at t = kT (see wire_joint_loop); the tip-force block depends only
    # on the held force, so it runs once per sample and sub-steps never re-run the learner. The
    # loops' plants are copies of one arm: one block serves every plant whose tip is the same body
    # index and point (one Python call per sample instead of one per loop)
    interaction = builder.AddNamedSystem(f"interaction_torque_{name}", InteractionTorque(config.arm.lengths))
    if tip_force is None or not tip_force.matches(plant):
        tip_force = builder.AddNamedSystem(f"tip_force_{name}", TipSpatialForce(plant))
    loop = wire_joint_loop(builder, T, name, plant, controller, interaction, tip_force, reference, measured_force,
                           held_force, disturbance)
    return loop, scene_graph, tip_force


def add_reference_source(builder: DiagramBuilder, config: ScenarioConfig, learned: CartesianLoop):
    """The task-space reference the joint loop follows: the learned loop's environment position,
    through the ``config.reference_filter_hz`` smoother when one is set (docs/decisions.md item 11).
    Returns the system whose ``position`` / ``next_position`` outputs the joint reference reads."""
    if config.reference_filter_hz is None:
        return learned.environment
    smoother = builder.AddNamedSystem("reference_smoother", ReferenceSmoother(
        config.reference_filter_hz, config.T, config.environment.x0))
    builder.Connect(learned.environment.GetOutputPort("next_position"), smoother.GetInputPort("next_position"))
    return smoother


def check_controllers(controllers) -> None:
    """Raise ``ValueError`` naming ``controllers`` unless each is one of :data:`CONTROLLERS`."""
    for name in controllers:
        if name not in CONTROLLERS:
            raise ValueError(f"controllers must be a subset of {CONTROLLERS}, got {name!r}")


def add_cartesian_side(builder: DiagramBuilder, config: ScenarioConfig, include_lqr: bool = True,
                       guard_next_reference: bool = True) -> FullHandles:
    """Everything the joint loops read and nothing of them: the exosystem, the learned Cartesian loop
    (+ its LQR twin), the reference source (:func:`add_reference_source`) and the IK
    :class:`JointReference`, with the loggers of q_bar_r(k) (``reference``) and of q_bar_r(k+1)
    (``next_reference``, sampled at kT). Nothing here reads a joint loop (each has its own plant, the
    arm never touches the environment), which is what lets ``diagrams.run.replay`` record it once.

    q_bar_r(k+1) is sampled at the update at kT, when the DOB controllers read it (a logger would read
    it at the publish before, earlier than any block). ``guard_next_reference``: sample it with a
    :class:`GuardedHold`, which keeps an unreachable IK target instead of raising (for a diagram in
    which no controller reads it: a recording, a PD-only run); else with a ``ZeroOrderHold``, which
    raises where the controllers would. Returns the handles (no loops yet)."""
    exosystem, sigma_log = add_exosystem(builder, config)
    learned = add_cartesian_loop(builder, config, exosystem, "learned")
    lqr = add_cartesian_loop(builder, config, exosystem, "lqr") if include_lqr else None
    reference = builder.AddNamedSystem(
        "joint_reference", JointReference(config.p_rest, config.nominal_arm.lengths, config.nominal_arm.q0, config.T))
    source = add_reference_source(builder, config, learned)
    builder.Connect(source.GetOutputPort("position"), reference.GetInputPort("position"))
    builder.Connect(source.GetOutputPort("next_position"), reference.GetInputPort("next_position"))
    hold = GuardedHold(4, config.T, (UnreachableError,)) if guard_next_reference else ZeroOrderHold(config.T, 4)
    next_reference = builder.AddNamedSystem("next_reference_sample", hold)
    builder.Connect(reference.GetOutputPort("next_reference"), next_reference.get_input_port())
    return FullHandles(exosystem, sigma_log, learned, lqr, reference,
                       LogVectorOutput(reference.GetOutputPort("reference"), builder, config.T),
                       next_reference_log=LogVectorOutput(next_reference.get_output_port(), builder, config.T),
                       next_reference_sample=next_reference)


def add_force_paths(builder: DiagramBuilder, config: ScenarioConfig, force) -> tuple[ZeroOrderHold, object]:
    """The learned force fe(k) (output port ``force``) as the joint loops get it: held on
    [kT, (k+1)T) by a ``ZeroOrderHold`` for the plants' tips, and measured for the controllers'
    interaction torque (through the seeded :class:`ForceSensor` when ``config.faults.sensor_active``).
    Returns ``(held_force system, measured-force output port)``."""
    n_axes = force.size()
    held_force = builder.AddNamedSystem("held_interaction_force", ZeroOrderHold(config.T, n_axes))
    builder.Connect(force, held_force.get_input_port())
    measured_force = force
    if config.faults.sensor_active:
        sensor = builder.AddNamedSystem("force_sensor", ForceSensor(
            n_axes, config.T, config.faults.force_noise_std, config.faults.force_dropout_probability,
            config.faults.seed))
        builder.Connect(measured_force, sensor.GetInputPort("force"))
        measured_force = sensor.GetOutputPort("measured_force")
    return held_force, measured_force


def add_joint_loops(builder: DiagramBuilder, config: ScenarioConfig, design, model: NominalModel,
                    controllers: tuple[str, ...], reference, measured_force, held_force) -> tuple[dict, object]:
    """One controller + its own true plant per name in ``controllers``, all reading ``reference``
    (a system with outputs ``reference`` and ``next_reference``), ``measured_force`` and
    ``held_force`` (:func:`add_force_paths`), and the disturbance torque d(t). Returns
    ``(loops by name, scene graph of the first loop's plant)``."""
    disturbance = add_joint_disturbance(builder, config)
    # the PD baseline always compensates gravity with the nominal arm (the paper preset's model has
    # only a constant G_hat)
    pd_gravity = nominal_model(config).gravity_torque if isinstance(design, PresetGains) else model.gravity_torque
    loops, scene_graphs, tip_force = {}, [], None
    for index, name in enumerate(controllers):
        if name == "pd":
            controller = PdGravityController(pd_gravity, config.T, config.pd.Kp, config.pd.Kd)
        else:
            controller = DobController.from_design(design, model, T=config.T, use_observer=(name == "dob"))
        loops[name], scene_graph, tip_force = _add_joint_loop(builder, config, name, controller, reference,
                                                              measured_force, held_force, disturbance,
                                                              visual=(index == 0), tip_force=tip_force)
        scene_graphs.append(scene_graph)
    return loops, next((graph for graph in scene_graphs if graph is not None), None)


def build_full_diagram(config: ScenarioConfig, design: DobDesign, model: NominalModel,
                       controllers: tuple[str, ...] = CONTROLLERS, include_lqr: bool = True
                       ) -> tuple[Diagram, FullHandles]:
    """Cartesian side (:func:`add_cartesian_side`: learned loop + LQR twin + joint reference) + one
    true plant per controller in ``controllers`` (``"dob"``, ``"no_dob"``, ``"pd"``). The DOB gains
    come from ``design`` (see :func:`design_controller`), the controllers' model from ``model``."""
    check_controllers(controllers)
    builder = DiagramBuilder()
    # the hold raises only where a controller reading q_bar_r(k+1) would (PD: "next_reference" unused)
    handles = add_cartesian_side(builder, config, include_lqr,
                                 guard_next_reference=all(name == "pd" for name in controllers))
    held_force, measured_force = add_force_paths(
        builder, config, handles.learned.impedance.GetOutputPort("interaction_force"))
    handles.loops, handles.scene_graph = add_joint_loops(builder, config, design, model, controllers,
                                                         handles.reference, measured_force, held_force)
    handles.nominal, handles.design = model, design
    diagram = builder.Build()
    diagram.set_name("impedance_learning_with_dob")
    return diagram, handles
