"""The benchmark's floors: the diagrams of ``scripts/benchmark.py`` with Drake systems in place of
every Python block, so that a row's wall time can be read against Drake's own cost of the same
topology (docs/performance.md).

- :func:`build_floor_diagram`: the two-link ``full`` (or ``dob_only``, or Cartesian-only) diagram
  built again from Drake primitives of the same port sizes (``ZeroOrderHold`` for each held /
  discrete state, ``MatrixGain`` / ``AffineSystem`` for each feedthrough output,
  ``ConstantVectorSource`` for time-only outputs), the same plants, disturbance sources, zero-order
  hold and loggers; with ``torques`` the *trajectory floor*, whose controllers replay a live run.
- :func:`build_panda_diagram`: the Panda's certified-run diagram, or with ``floor=True`` the same
  diagram built again with every Python-defined block swapped for a :func:`_stand_in` of the same
  ports (the controllers a held PD law around q0); :func:`count_python_blocks` counts what is left.
"""
from __future__ import annotations

import contextlib
from unittest import mock

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.multibody.tree import FixedOffsetFrame, LinearBushingRollPitchYaw
from pydrake.systems.framework import Diagram, DiagramBuilder, PortDataType
from pydrake.trajectories import PiecewisePolynomial
from pydrake.systems.primitives import (AffineSystem, ConstantValueSource, ConstantVectorSource, Demultiplexer, LogVectorOutput,
                                        MatrixGain, Multiplexer, PassThrough, TrajectorySource, ZeroOrderHold)

from diagrams.config import ScenarioConfig
from diagrams.wiring.full import CONTROLLERS, add_joint_disturbance, nominal_model
import diagrams.wiring.robot as robot_build
import diagrams.wiring.robot_contact as robot_contact_build
from diagrams.wiring.robot import pd_gains
from diagrams.wiring.scenario import build_scenario_diagram
from systems.contact_medium import FrameKinematics, axis_indices
from systems.dob import DobController, PdGravityController
from systems.arm import build_arm_plant
from systems.robot import build_robot_plant
from systems.reference import TipSpatialForce


# ----------------------------------------------------------------------------------------------
# The two-link floor: the same topology with Drake systems only
# ----------------------------------------------------------------------------------------------
def _held(builder, name, T, size, source):
    """A discrete held state (ZeroOrderHold, period T) fed by ``source``: a Python block's memory."""
    hold = builder.AddNamedSystem(name, ZeroOrderHold(T, size))
    builder.Connect(source, hold.get_input_port())
    return hold


def _static(builder, name, sizes, out_size, offset=None, gain=0.0):
    """Stateless feedthrough with inputs of ``sizes`` (Multiplexer + AffineSystem y = D u + y0)."""
    total = int(sum(sizes))
    D = np.zeros((out_size, total))
    D[:, :min(out_size, total)] += gain * np.eye(out_size, min(out_size, total))
    y0 = np.zeros(out_size) if offset is None else np.asarray(offset, float)
    affine = builder.AddNamedSystem(name, AffineSystem(np.zeros((0, 0)), np.zeros((0, total)), np.zeros(0),
                                                       np.zeros((out_size, 0)), D, y0))
    if len(sizes) == 1:
        return affine, [affine.get_input_port()]
    mux = builder.AddNamedSystem(f"{name}_mux", Multiplexer([int(s) for s in sizes]))
    builder.Connect(mux.get_output_port(), affine.get_input_port())
    return affine, [mux.get_input_port(i) for i in range(len(sizes))]


def _floor_cartesian_loop(builder, config, sigma_port, suffix, lqr):
    T, n, m = config.T, 2, config.exosystem.m
    oracle = builder.AddNamedSystem(f"oracle{suffix}", ConstantVectorSource(np.ones(2 * n)))
    parameters = builder.AddNamedSystem(f"parameters{suffix}", ConstantVectorSource(np.ones(2 * n)))
    # impedance: force = feedthrough of [position, sigma (, oracle)]; gain from its memory; cost_to_go
    sizes = [n, n * m] + ([2 * n] if lqr else [])
    force, force_inputs = _static(builder, f"impedance_force{suffix}", sizes, n, gain=-0.5)
    # environment: next = feedthrough of the force, position = held next
    next_position = builder.AddNamedSystem(f"environment_next{suffix}", MatrixGain(0.9 * np.eye(n)))
    builder.Connect(force.get_output_port(), next_position.get_input_port())
    position = _held(builder, f"environment{suffix}", T, n, next_position.get_output_port())
    builder.Connect(position.get_output_port(), force_inputs[0])
    builder.Connect(sigma_port, force_inputs[1])
    if lqr:
        builder.Connect(oracle.get_output_port(), force_inputs[2])
    memory = _held(builder, f"impedance_memory{suffix}", T, n, force.get_output_port())
    gain = builder.AddNamedSystem(f"impedance_gain{suffix}", MatrixGain(np.ones((n * (1 + m), n))))
    builder.Connect(memory.get_output_port(), gain.get_input_port())
    cost, cost_inputs = _static(builder, f"impedance_cost{suffix}", [n, n * m] + ([2 * n] if lqr else []), n)
    builder.Connect(position.get_output_port(), cost_inputs[0])
    builder.Connect(sigma_port, cost_inputs[1])
    if lqr:
        builder.Connect(oracle.get_output_port(), cost_inputs[2])
    for port in (position.get_output_port(), force.get_output_port(), gain.get_output_port(),
                 cost.get_output_port(), parameters.get_output_port()):
        LogVectorOutput(port, builder, T)
    return position, next_position, force


def _trajectory_controller(builder, name: str, live: tuple, size: int, plant, Kp, Kd):
    """The trajectory floor's controller: the live run's torque tau(k) plus a PD on the deviation
    from the live run's state, ``tau(k) + Kp (q_live - q) + Kd (v_live - v)``, all Drake systems (a
    ``TrajectorySource`` of [tau; q_live; v_live] with zero-order hold, a ``Multiplexer`` with the
    plant state, an ``AffineSystem``), so the plant follows the live trajectory (an open-loop
    replay drifts off it within 0.5 s). Returns the system whose output the held state samples.

    ``live`` = (times (N,), torques (N, n), states (N, 2n)) of the live loop's loggers: the torque
    logged at t_k is the held tau(k-1), so sample k+1 is tau(k); the state at t_k is sample k."""
    times, torque, state = live
    n = torque.shape[1]
    samples = np.vstack([torque[1:].T, state[:-1].T])
    source = builder.AddNamedSystem(f"controller_replay_{name}",
                                    TrajectorySource(PiecewisePolynomial.ZeroOrderHold(times[:-1], samples)))
    gains = np.hstack([np.diag(Kp), np.diag(Kd)])
    D = np.zeros((size, 3 * n + 2 * n))
    D[:n, :n] = np.eye(n)
    D[:n, n:3 * n] = gains
    D[:n, 3 * n:] = -gains
    law = builder.AddNamedSystem(f"controller_law_{name}", AffineSystem(
        np.zeros((0, 0)), np.zeros((0, D.shape[1])), np.zeros(0), np.zeros((size, 0)), D, np.zeros(size)))
    mux = builder.AddNamedSystem(f"controller_mux_{name}", Multiplexer([3 * n, 2 * n]))
    builder.Connect(source.get_output_port(), mux.get_input_port(0))
    builder.Connect(plant.get_state_output_port(), mux.get_input_port(1))
    builder.Connect(mux.get_output_port(), law.get_input_port())
    return law


def _constant_tip_force(builder, plant):
    """The tip force as a constant spatial force source (Drake still forms J^T F at every stage)."""
    tip = TipSpatialForce(plant)
    spatial = ExternallyAppliedSpatialForce()
    spatial.body_index, spatial.p_BoBq_B = tip.body_index, tip.p_BoTip_B
    spatial.F_Bq_W = SpatialForce(np.zeros(3), np.array([0.01, 0.01, 0.0]))
    return builder.AddNamedSystem("tip_force", ConstantValueSource(AbstractValue.Make([spatial])))


def build_floor_diagram(config: ScenarioConfig, controllers=("dob", "no_dob", "pd"), include_lqr=True,
                        joint=True, torques: dict | None = None):
    """The full (or Cartesian-only, ``joint=False``) diagram with Drake systems in place of Python.

    ``torques`` (the *trajectory floor*): {loop name: (sample times (N,), logged torques (N, n),
    logged states (N, 2n))} of a live run; each controller is then :func:`_trajectory_controller`
    (the live torques plus a PD on the deviation from the live states, Drake systems only), so the
    plants move as in the live run and the integrator does the live run's work (the PD law around
    q(0) keeps them at rest: ~1 RK3 step per tick instead of ~3)."""
    T, n, m = config.T, 2, config.exosystem.m
    builder = DiagramBuilder()
    sigma_next = builder.AddNamedSystem("exosystem_next", MatrixGain(np.eye(n * m)))
    sigma = _held(builder, "exosystem", T, n * m, sigma_next.get_output_port())
    builder.Connect(sigma.get_output_port(), sigma_next.get_input_port())
    LogVectorOutput(sigma.get_output_port(), builder, T)
    position, next_position, force = _floor_cartesian_loop(builder, config, sigma.get_output_port(), "", False)
    if include_lqr:
        _floor_cartesian_loop(builder, config, sigma.get_output_port(), "_lqr", True)
    if joint:
        smoother_next = builder.AddNamedSystem("smoother_next", MatrixGain(np.eye(n)))
        builder.Connect(next_position.get_output_port(), smoother_next.get_input_port())
        smoother = _held(builder, "reference_smoother", T, n, smoother_next.get_output_port())
        q0 = np.asarray(config.nominal_arm.q0, float)
        reference, ref_in = _static(builder, "joint_reference", [n], 4, offset=np.concatenate([q0, [0, 0]]))
        builder.Connect(smoother.get_output_port(), ref_in[0])
        next_reference, next_in = _static(builder, "joint_next_reference", [n], 4,
                                          offset=np.concatenate([q0, [0, 0]]))
        builder.Connect(smoother_next.get_output_port(), next_in[0])
        _held(builder, "joint_reference_memory", T, 4, reference.get_output_port())   # ~ [q_r(k-1), started]
        LogVectorOutput(reference.get_output_port(), builder, T)
        # q_bar_r(k+1) sampled at kT for its logger (diagrams.wiring.full.add_cartesian_side)
        LogVectorOutput(_held(builder, "next_reference_sample", T, 4, next_reference.get_output_port())
                        .get_output_port(), builder, T)
        disturbance = add_joint_disturbance(builder, config)
        held_force = builder.AddNamedSystem("held_interaction_force", ZeroOrderHold(T, n))
        builder.Connect(force.get_output_port(), held_force.get_input_port())
        model = nominal_model(config)
        g0 = model.gravity_torque(q0)
        tip_force = None        # one block for every plant, as in diagrams.wiring.full
        for name in controllers:
            plant = builder.AddNamedSystem(f"plant_{name}", build_arm_plant(config.arm, 0.0))
            plant.SetDefaultPositions(q0)
            interaction, it_in = _static(builder, f"interaction_torque_{name}", [4, n], n)
            builder.Connect(plant.get_state_output_port(), it_in[0])
            builder.Connect(force.get_output_port(), it_in[1])
            tip_force = tip_force or _constant_tip_force(builder, plant)
            builder.Connect(tip_force.get_output_port(), plant.get_applied_spatial_force_input_port())
            builder.Connect(disturbance.get_output_port(0), plant.get_applied_generalized_force_input_port())
            # controller: held [torque, F_hat, saturation, xi_e (, b)] from a PD law around q0 with
            # the gravity torque at q0 (keeps the plant at rest like the real loop)
            size = n + 2 * n + n + 2 * n + (n if name == "dob" else 0)
            D = np.zeros((size, 4 + 4 + 4 + n))
            D[:n, :4] = -np.hstack([np.diag(config.pd.Kp), np.diag(config.pd.Kd)])
            D[:n, 4:8] = np.hstack([np.diag(config.pd.Kp), np.diag(config.pd.Kd)])
            y0 = np.zeros(size)
            y0[:n] = g0
            if torques is not None:
                law = _trajectory_controller(builder, name, torques[name], size, plant, config.pd.Kp, config.pd.Kd)
            else:
                law = builder.AddNamedSystem(f"controller_law_{name}", AffineSystem(
                    np.zeros((0, 0)), np.zeros((0, D.shape[1])), np.zeros(0), np.zeros((size, 0)), D, y0))
                mux = builder.AddNamedSystem(f"controller_mux_{name}", Multiplexer([4, 4, 4, n]))
                builder.Connect(mux.get_output_port(), law.get_input_port())
                builder.Connect(plant.get_state_output_port(), mux.get_input_port(0))
                builder.Connect(reference.get_output_port(), mux.get_input_port(1))
                builder.Connect(next_reference.get_output_port(), mux.get_input_port(2))
                builder.Connect(interaction.get_output_port(), mux.get_input_port(3))
            held = _held(builder, f"controller_{name}", T, size, law.get_output_port())
            split = builder.AddNamedSystem(f"controller_outputs_{name}", Demultiplexer(
                [n, 2 * n, n, 2 * n] + ([n] if name == "dob" else [])))
            builder.Connect(held.get_output_port(), split.get_input_port())
            builder.Connect(split.get_output_port(0), plant.get_actuation_input_port())
            for port in (plant.get_state_output_port(), split.get_output_port(0), split.get_output_port(1),
                         split.get_output_port(2), interaction.get_output_port()):
                LogVectorOutput(port, builder, T)
    diagram = builder.Build()
    diagram.set_name("floor")
    return diagram


# ----------------------------------------------------------------------------------------------
# The Panda rows' floor: any built diagram with its Python blocks swapped for Drake systems
# ----------------------------------------------------------------------------------------------
def _python_defined(system) -> bool:
    """A block whose code runs in Python: a leaf system defined outside pydrake, or a diagram holding
    one (``ForceSensor``); a Python-defined diagram of Drake systems only (the smoother, the
    exosystem) is Drake's own cost and stays."""
    if isinstance(system, Diagram):
        return any(_python_defined(child) for child in system.GetSystems())
    return not type(system).__module__.startswith("pydrake")


def _output_values(system, context) -> dict:
    """{output name: value at ``context``} (vector: array, abstract: a copy; None when it raises)."""
    values = {}
    for i in range(system.num_output_ports()):
        port = system.get_output_port(i)
        try:
            vector = port.get_data_type() == PortDataType.kVectorValued
            values[port.get_name()] = np.array(port.Eval(context)) if vector else port.EvalAbstract(context).Clone()
        except Exception:   # noqa: BLE001 - a value that cannot be computed at t = 0: zeros / the port's model
            values[port.get_name()] = None
    return values


def _stand_in(system, values: dict, T: float, pd: tuple | None) -> Diagram:
    """A Drake diagram with ``system``'s port names, order and sizes: vector inputs into one
    ``Multiplexer``, abstract ones into a ``PassThrough``; one ``ZeroOrderHold`` (period T) per discrete
    state group fed by an ``AffineSystem`` of the inputs; each vector output an ``AffineSystem`` of the
    inputs (feedthrough), a held ``AffineSystem`` (a held output) or a ``ConstantVectorSource``, at its
    value in the live diagram's initial context; abstract outputs a ``ConstantValueSource`` of that
    value. ``pd`` = (Kp (n,), Kd (n,), torque at q0 (n,), q0 (n,)): a controller, whose held
    ``torque`` is the PD law around q0 on its ``state`` input (keeps its plant near rest)."""
    builder = DiagramBuilder()
    inputs = [system.get_input_port(i) for i in range(system.num_input_ports())]
    vectors = [p for p in inputs if p.get_data_type() == PortDataType.kVectorValued]
    mux = builder.AddSystem(Multiplexer([p.size() for p in vectors])) if vectors else None
    for port in inputs:
        if port.get_data_type() == PortDataType.kVectorValued:
            builder.ExportInput(mux.get_input_port(vectors.index(port)), port.get_name())
        else:
            through = builder.AddSystem(PassThrough(port.Allocate()))
            builder.ExportInput(through.get_input_port(), port.get_name())
    width = int(sum(p.size() for p in vectors))

    def affine(size: int, y0, D=None):
        if mux is None:
            return builder.AddSystem(ConstantVectorSource(np.asarray(y0, float)))
        law = builder.AddSystem(AffineSystem(np.zeros((0, 0)), np.zeros((0, width)), np.zeros(0), np.zeros((size, 0)),
                                             np.zeros((size, width)) if D is None else D, np.asarray(y0, float)))
        builder.Connect(mux.get_output_port(), law.get_input_port())
        return law

    def held(size: int, y0, D=None):
        hold = builder.AddSystem(ZeroOrderHold(T, size))
        builder.Connect(affine(size, y0, D).get_output_port(), hold.get_input_port())
        return hold

    context = system.CreateDefaultContext()
    for group in range(context.num_discrete_state_groups()):
        held(context.get_discrete_state(group).size(), np.zeros(context.get_discrete_state(group).size()))
    has_state = context.num_discrete_state_groups() > 0 or context.num_abstract_states() > 0
    for j in range(system.num_output_ports()):
        port, value = system.get_output_port(j), values.get(system.get_output_port(j).get_name())
        if port.get_data_type() != PortDataType.kVectorValued:
            out = builder.AddSystem(ConstantValueSource(value if value is not None else port.Allocate()))
        else:
            y0 = np.zeros(port.size()) if value is None else value
            feedthrough = any(system.HasDirectFeedthrough(i, j) for i in range(len(inputs)))
            if pd is not None and port.get_name() == "torque":
                out = held(port.size(), *_pd_law(vectors, width, pd))
            elif feedthrough:
                out = affine(port.size(), y0)
            elif has_state:
                out = held(port.size(), y0)
            else:
                out = builder.AddSystem(ConstantVectorSource(y0))
        builder.ExportOutput(out.get_output_port(0), port.get_name())
    diagram = builder.Build()
    diagram.set_name(f"floor_{system.get_name()}")
    return diagram


def _pd_law(vectors: list, width: int, pd: tuple) -> tuple:
    """(y0, D) of ``tau = tau0 + Kp (q0 - q) - Kd v`` on the ``state`` input among the multiplexed ``vectors``."""
    Kp, Kd, tau0, q0 = pd
    n = len(Kp)
    start = sum(p.size() for p in vectors[:[p.get_name() for p in vectors].index("state")])
    D = np.zeros((n, width))
    D[:, start:start + n] = -np.diag(Kp)
    D[:, start + n:start + 2 * n] = -np.diag(Kd)
    return tau0 + Kp * q0, D


class _FloorBuilder(DiagramBuilder):
    """A ``DiagramBuilder`` that adds :func:`_stand_in` in place of every Python-defined system
    (``values``: the live diagram's initial output values by system name; ``pd``: the controllers' law)."""

    def __init__(self, values: dict, T: float, pd: tuple):
        super().__init__()
        self.values, self.T, self.pd = values, T, pd

    def _swap(self, system, name: str):
        if not _python_defined(system):
            return system
        controller = isinstance(system, (DobController, PdGravityController))
        return self.stand_in(system, self.values.get(name, {}), self.T, self.pd if controller else None)

    @staticmethod
    def stand_in(system, values: dict, T: float, pd: tuple | None):
        """What replaces the Python-defined ``system`` (:func:`_stand_in`; the null rows' builder a
        ``diagrams.studies.benchmark_null.NullBlock``)."""
        return _stand_in(system, values, T, pd)

    def AddNamedSystem(self, name, system):
        return super().AddNamedSystem(name, self._swap(system, name))

    def AddSystem(self, system):
        return super().AddSystem(self._swap(system, system.get_name()))


PANDA_BUILDER_MODULES = (robot_build, robot_contact_build)   # where the Panda diagrams create their builder


def contact_floor_medium(config, robot) -> tuple:
    """The contact floor's medium and set point: ((Ce, Ke) per world axis (3,), zeros off the learned
    axes, from the profile's sample 0), the joint target q_t (n,) whose contact frame sits at the
    set point p_rest + sigma0 (the learned axes 6 mm deep at the defaults; nominal model, Newton
    steps on pinv(J)) and the torque at q_t that balances the true arm's gravity and the medium's
    force there (the floor is no controller: it holds the arm where the live run keeps it)."""
    contact = config.contact
    frame = contact.frame or robot.end_effector_frame
    index = axis_indices(contact.axes)
    Ce, Ke = np.zeros(3), np.zeros(3)
    Ce[index], Ke[index] = (np.asarray(v, float) for v in config.environment.profile()(0, len(index)))
    depth = np.zeros(3)
    depth[index] = np.atleast_2d(np.asarray(config.exosystem.sigma0, float))[index, 0]
    kinematics = FrameKinematics(robot.nominal_plant, frame)
    state = np.concatenate([robot.q0, np.zeros(robot.n)])
    p_rest = kinematics.evaluate(state)[0]
    for _ in range(20):
        p, J = kinematics.evaluate(state)
        state[:robot.n] += np.linalg.pinv(J) @ (p_rest + depth - p)
    q_t = state[:robot.n].copy()
    _, J = kinematics.evaluate(state)
    plant = robot.true_plant                       # the true arm's gravity: the floor holds the set point
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q_t)
    torque = -np.asarray(plant.CalcGravityGeneralizedForces(context), float) + J.T @ (Ke * depth)
    return (Ce, Ke), p_rest, q_t, torque


def _bushing_plant(coefficients, R_W_frame):
    """``contact_plant`` of the floor: the true plant with the medium as Drake's
    ``LinearBushingRollPitchYaw`` (force stiffness Ke, damping Ce per world axis at the sample-0
    values, no torque) between a world frame at p_rest and a frame at the contact frame's origin that
    is world-aligned at q0: the medium in C++, inside the plant's own dynamics."""
    Ce, Ke = coefficients

    def build(robot, frame, p_rest, profile, axes):
        def add_medium(plant):
            rest = plant.AddFrame(FixedOffsetFrame("medium_rest", plant.world_frame(), RigidTransform(p_rest)))
            tool = plant.AddFrame(FixedOffsetFrame("medium_tool", plant.GetFrameByName(frame),
                                                   RigidTransform(RotationMatrix(R_W_frame.T), np.zeros(3))))
            plant.AddForceElement(LinearBushingRollPitchYaw(rest, tool, np.zeros(3), np.zeros(3), Ke, Ce))
        return build_robot_plant(robot.config, true_plant=True, before_finalize=add_medium)[0]
    return build


def live_values(diagram) -> dict:
    """{Python-defined subsystem name: its output values in ``diagram``'s default context} (the values
    the stand-ins of a floor or null build hold)."""
    context = diagram.CreateDefaultContext()
    return {system.get_name(): _output_values(system, system.GetMyContextFromRoot(context))
            for system in diagram.GetSystems() if _python_defined(system)}


def patched_build(patches, build):
    """``build()`` with every ``mock.patch`` of ``patches`` active (the builders' own DiagramBuilder and
    the contact floor's plant, for this build only)."""
    with contextlib.ExitStack() as stack:
        for patch in patches:
            stack.enter_context(patch)
        return build()


def _panda_builds(setup: tuple, mode: str, floor: bool, builder=_FloorBuilder):
    """(build() -> (diagram, handles), the patches of a floor build) of :func:`build_panda_diagram`;
    ``builder``: the ``_FloorBuilder`` class whose ``stand_in`` replaces the Python blocks."""
    config, robot, model, design = setup
    controllers = CONTROLLERS if mode == "paper" else ("dob",)

    def build():
        return build_scenario_diagram(config, design, model, controllers, mode, None, robot)

    if not floor:
        return build, []
    values = live_values(build()[0])
    Kp, Kd = pd_gains(robot, model)
    pd = (Kp, Kd, np.asarray(model.gravity_torque(robot.q0), float), np.asarray(robot.q0, float))
    patches = []
    if mode == "contact":      # the arm pushed into the medium (a Drake force element), held at the set point
        coefficients, p_rest, q_t, torque = contact_floor_medium(config, robot)
        frame = config.contact.frame or robot.end_effector_frame
        R = robot.nominal_plant.GetFrameByName(frame).CalcPoseInWorld(_positions(robot)).rotation().matrix()
        pd = (Kp, Kd, torque, q_t)
        patches.append(mock.patch.object(robot_contact_build, "contact_plant", _bushing_plant(coefficients, R)))
    patches += [mock.patch.object(module, "DiagramBuilder", lambda: builder(values, config.T, pd))
                for module in PANDA_BUILDER_MODULES]
    return build, patches


def _positions(robot):
    context = robot.nominal_plant.CreateDefaultContext()
    robot.nominal_plant.SetPositions(context, robot.q0)
    return context


def build_panda_diagram(setup: tuple, mode: str, floor: bool = False, with_handles: bool = False):
    """The certified run's diagram of the Panda in ``mode`` (paper: ``dob``, ``no_dob``, ``pd`` and the
    LQR twin; contact: the learned loop and its oracle twin), or with ``floor`` the same diagram built
    again with every Python block replaced by :func:`_stand_in` (same plants, Drake sources,
    holds, loggers and integrator; the controllers a PD law around q0 with the nominal gravity at q0).
    The contact floor keeps the arm in the medium: the medium is a Drake force element of each plant
    (:func:`_bushing_plant`) and the PD law holds the set point 6 mm deep (:func:`contact_floor_medium`).
    ``setup``: (config, robot, nominal model, design) of :func:`diagrams.studies.benchmark.panda_setup`.
    With ``with_handles``: (diagram, handles)."""
    build, patches = _panda_builds(setup, mode, floor)
    diagram, handles = patched_build(patches, build)
    if floor:
        diagram.set_name(f"floor_panda_{mode}")
    return (diagram, handles) if with_handles else diagram


def floor_contact_force(setup: tuple, duration: float) -> dict:
    """The contact floor's force: one run of its diagram for ``duration`` [s]; the medium's force
    -(Ke x + Ce xdot) per learned axis at every sample from the logged plant state (true plant
    kinematics), its mean |fe| [N] over samples and axes (``mean_abs_force_N``) and per axis."""
    from pydrake.systems.analysis import Simulator
    from diagrams.run.simulate import configure_integrator

    config, robot = setup[0], setup[1]
    diagram, handles = build_panda_diagram(setup, "contact", floor=True, with_handles=True)
    simulator = Simulator(diagram)
    configure_integrator(simulator, config)
    simulator.AdvanceTo(duration)
    loop = handles.loops["learned"]
    states = loop.joint.state_log.FindLog(simulator.get_context()).data().T
    (Ce, Ke), p_rest, _, _ = contact_floor_medium(config, robot)
    index = axis_indices(config.contact.axes)
    kinematics = FrameKinematics(loop.joint.plant, config.contact.frame or robot.end_effector_frame)
    forces = []
    for state in states:
        p, J = kinematics.evaluate(state)
        forces.append(-(Ke * (p - p_rest) + Ce * (J @ state[robot.n:]))[index])
    forces = np.abs(np.asarray(forces))
    return {"mean_abs_force_N": float(forces.mean()), "mean_abs_force_per_axis_N": forces.mean(axis=0).tolist(),
            "samples": int(len(forces))}


def count_python_blocks(diagram) -> int:
    """How many subsystems of ``diagram`` run Python (:func:`_python_defined`): 0 for a floor."""
    return sum(1 for system in diagram.GetSystems() if _python_defined(system))
