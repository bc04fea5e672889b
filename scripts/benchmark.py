#!/usr/bin/env python
"""How fast the diagrams simulate: wall time per row, real-time factor, cost per block and of the
LMI design (what is measured and how: docs/performance.md).

    python scripts/benchmark.py --out out/            # the full benchmark (several minutes)
    python scripts/benchmark.py --quick --out out/    # reduced: 2 s simulated, 1 repeat (CI)

Output: the header and the result table on stdout, progress (one line per timed run) on stderr
(``--quiet``: none), ``DIR/benchmark.json`` with every number.

Rows (every one simulated for ``--duration`` s, default 251.4 s = two environment periods):

- ``full``: the default full scenario = the diagram of the *final* run of
  ``scripts/reproduce_paper.py`` (``diagrams.wiring.full.build_full_diagram`` with ``ScenarioConfig()``:
  learned Cartesian loop + LQR twin + reference smoother + IK + three true plants ``dob``,
  ``no_dob``, ``pd``, all loggers), error-controlled RK3 at accuracy 1e-6, max step T, with the
  ``DivergenceMonitor`` as in production. The DOB design uses fixed bounds (``--wbar``,
  ``--dbar``); the calibration runs of ``run_full`` are not part of the row.
- ``dob_only``: the production loop without baselines: learned loop + DOB + one plant.
- ``cartesian``: learned loop + LQR twin (``build_cartesian_diagram``), monitor on.
- ``floor``: the ``full`` diagram with every Python block replaced by Drake systems of the same
  port sizes (``ZeroOrderHold`` for each held / discrete state, ``MatrixGain`` / ``AffineSystem``
  for each feedthrough output, ``ConstantVectorSource`` for time-only outputs), the same plants,
  disturbance sources, zero-order hold, loggers and integrator, no monitor: Drake's own cost.
  ``floor_dob_only`` and ``floor_cartesian`` likewise.

- ``panda_full``: the diagram of the certified run of ``scripts/reproduce_paper.py --robot panda``
  (3 learners + LQR twins, smoother, differential IK, three true 7-joint plants), over
  ``--panda-duration`` (default 130 s, the run's length), sector design at wbar = 8.53, dbar =
  0.395 N m; ``panda_contact``: the certified run's diagram of ``--robot panda --mode contact``
  (learned loop + oracle twin in the medium), over ``--panda-contact-duration`` (default 20 s of
  the run's 251.4 s: a contact second costs ~1 s). ``floor_panda_full``, ``floor_panda_contact``:
  the same diagrams built again with every Python block swapped for Drake systems of the same ports
  (``build_panda_diagram(..., floor=True)``), the controllers a PD law around q0.

Per-block costs are microseconds per tick of one block on a context taken from a simulated state
(inputs fixed, time advanced by T before each call so nothing is served from the cache).
"""
from __future__ import annotations

import argparse
import contextlib
import json
import resource
import statistics
import sys
import time
from pathlib import Path
from unittest import mock

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder, PortDataType
from pydrake.trajectories import PiecewisePolynomial
from pydrake.systems.primitives import (AffineSystem, ConstantValueSource, ConstantVectorSource, Demultiplexer, LogVectorOutput,
                                        MatrixGain, Multiplexer, PassThrough, TrajectorySource, ZeroOrderHold)

from diagrams import cli
from diagrams.wiring.cartesian import build_cartesian_diagram
from diagrams.config import ScenarioConfig
from diagrams.wiring.full import add_joint_disturbance, build_full_diagram, design_controller, nominal_model
from diagrams.run.monitor import DivergenceMonitor
from diagrams.run.lockstep import lcm_episode   # controller_tick
from diagrams.run.robot_run import design_robot_controller, robot_scenario
import diagrams.wiring.robot as robot_build
import diagrams.wiring.robot_contact as robot_contact_build
from diagrams.wiring.full import CONTROLLERS
from diagrams.wiring.robot import pd_gains
from diagrams.wiring.robot_contact import robot_contact_scenario
from diagrams.wiring.scenario import build_scenario_diagram
from systems.dob import DobController, PdGravityController
from systems.nominal_model import nominal_model_from_robot
from systems.robot import load_robot
from diagrams.run.simulate import configure_integrator
from systems.arm import build_arm_plant
from systems.reference import TipSpatialForce
from systems.qlearning import exogenous_lqr_gain

ROOT = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------------------------
# The floor: the same topology with Drake systems only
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
# The Panda rows and their floor: any built diagram with its Python blocks swapped for Drake systems
# ----------------------------------------------------------------------------------------------
PANDA_BOUNDS = (8.53, 0.395)     # wbar, dbar [N m] of the default 130 s Panda run's design (docs/robots.md)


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
        return _stand_in(system, self.values.get(name, {}), self.T, self.pd if controller else None)

    def AddNamedSystem(self, name, system):
        return super().AddNamedSystem(name, self._swap(system, name))

    def AddSystem(self, system):
        return super().AddSystem(self._swap(system, system.get_name()))


PANDA_BUILDER_MODULES = (robot_build, robot_contact_build)   # where the Panda diagrams create their builder


def build_panda_diagram(setup: tuple, mode: str, floor: bool = False):
    """The certified run's diagram of the Panda in ``mode`` (paper: ``dob``, ``no_dob``, ``pd`` and the
    LQR twin; contact: the learned loop and its oracle twin), or with ``floor`` the same diagram built
    again with every Python block replaced by :func:`_stand_in` (same plants, Drake sources,
    holds, loggers and integrator; the controllers a PD law around q0 with the nominal gravity at q0).
    ``setup``: (config, robot, nominal model, design) of :func:`panda_setup`."""
    config, robot, model, design = setup
    controllers = CONTROLLERS if mode == "paper" else ("dob",)

    def build():
        return build_scenario_diagram(config, design, model, controllers, mode, None, robot)[0]

    if not floor:
        return build()
    live = build()
    context = live.CreateDefaultContext()
    values = {system.get_name(): _output_values(system, system.GetMyContextFromRoot(context))
              for system in live.GetSystems() if _python_defined(system)}
    Kp, Kd = pd_gains(robot, model)
    pd = (Kp, Kd, np.asarray(model.gravity_torque(robot.q0), float), np.asarray(robot.q0, float))
    with contextlib.ExitStack() as stack:   # the builders' own DiagramBuilder, for this build only
        for module in PANDA_BUILDER_MODULES:
            stack.enter_context(mock.patch.object(module, "DiagramBuilder", lambda: _FloorBuilder(values, config.T, pd)))
        diagram = build()
    diagram.set_name(f"floor_panda_{mode}")
    return diagram


def count_python_blocks(diagram) -> int:
    """How many subsystems of ``diagram`` run Python (:func:`_python_defined`): 0 for a floor."""
    return sum(1 for system in diagram.GetSystems() if _python_defined(system))


# ----------------------------------------------------------------------------------------------
# timing
# ----------------------------------------------------------------------------------------------
def time_run(diagram, config, duration: float, monitor: bool) -> tuple[float, dict | None]:
    """Wall seconds of Initialize + AdvanceTo(duration) on a fresh simulator (build excluded), and
    the integrator's counts (None without continuous state)."""
    simulator = Simulator(diagram)
    continuous = diagram.CreateDefaultContext().num_continuous_states() > 0
    if continuous:
        configure_integrator(simulator, config)
    if monitor:
        simulator.set_monitor(DivergenceMonitor(diagram))
    start = time.perf_counter()
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    wall = time.perf_counter() - start
    return wall, (integrator_counts(simulator) if continuous else None)


def live_torques(config, design, model, duration: float) -> tuple[dict, dict]:
    """{loop: (sample times, logged torques, logged states)} of one live run of the full diagram
    (for the trajectory floor, :func:`_trajectory_controller`) and that run's integrator counts."""
    diagram, handles = build_full_diagram(config, design, model)
    simulator = Simulator(diagram)
    configure_integrator(simulator, config)
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    context = simulator.get_context()
    torques = {}
    for name, loop in handles.loops.items():
        log = loop.torque_log.FindLog(context)
        states = loop.state_log.FindLog(context).data().T.copy()
        torques[name] = (log.sample_times().copy(), log.data().T.copy(), states)
    return torques, integrator_counts(simulator)


def integrator_counts(simulator) -> dict:
    integrator = simulator.get_integrator()
    return {"steps": int(integrator.get_num_steps_taken()),
            "derivative_evaluations": int(integrator.get_num_derivative_evaluations())}


def summary(values: list[float]) -> dict:
    return {"median": float(statistics.median(values)), "min": float(min(values)), "max": float(max(values)),
            "runs": [float(v) for v in values]}


def measure(rows: dict, config, duration: float, repeats: int, warmup: float, log=lambda text: None) -> dict:
    """Interleaved repeats (each row once per round, so background load hits all rows alike);
    ``log(text)`` receives one progress line per timed run."""
    walls: dict = {name: [] for name in rows}
    counts: dict = {}
    for name, (factory, monitor) in rows.items():
        time_run(factory(), config, warmup, monitor)         # warm-up: imports, caches, JIT of numpy paths
    for round_index in range(repeats):
        for name, (factory, monitor) in rows.items():
            wall, counts[name] = time_run(factory(), config, duration, monitor)
            walls[name].append(wall)
            log(f"  round {round_index + 1}/{repeats} {name:16s} {wall:8.3f} s")
    n_ticks = int(round(duration / config.T))
    result = {}
    for name, values in walls.items():
        s = summary(values)
        result[name] = {"wall_s": s, "simulated_s": duration, "real_time_factor": duration / s["median"],
                        "us_per_control_step": 1e6 * s["median"] / n_ticks, "control_steps": n_ticks,
                        "integrator": counts[name]}
    return result


def _time_calls(function, count: int, repeats: int) -> float:
    """Median over ``repeats`` of the mean microseconds per call of ``function(i)``, i = 0..count-1."""
    values = []
    for _ in range(repeats):
        start = time.perf_counter()
        for i in range(count):
            function(i)
        values.append(1e6 * (time.perf_counter() - start) / count)
    return float(statistics.median(values))


def block_costs(config, design, model, count: int, repeats: int) -> dict:
    """Microseconds per tick of each Python block on a state taken from a 3 s simulation."""
    diagram, handles = build_full_diagram(config, design, model)
    simulator = Simulator(diagram)
    configure_integrator(simulator, config)
    simulator.AdvanceTo(3.0)
    root = simulator.get_context()
    T, t0 = config.T, root.get_time()

    def standalone(system):
        """A fresh context of ``system`` with the simulated state and inputs fixed to their values."""
        context = system.CreateDefaultContext()
        sub = system.GetMyContextFromRoot(root)
        context.SetTimeStateAndParametersFrom(sub)
        for i in range(system.num_input_ports()):
            port = system.get_input_port(i)
            port.FixValue(context, port.Eval(sub))
        return context

    def per_tick(system, outputs):
        """One tick: time advanced, state re-set and inputs re-fixed (so every cache entry is stale),
        all ``outputs`` evaluated once and the discrete update computed. The cost of the
        invalidation alone (same loop without the evaluations) is subtracted."""
        context = standalone(system)
        ports = [system.GetOutputPort(name) for name in outputs]
        inputs = [(system.get_input_port(i), system.get_input_port(i).Eval(context))
                  for i in range(system.num_input_ports())]
        groups = [(i, context.get_discrete_state(i).value().copy()) for i in range(context.num_discrete_state_groups())]
        has_update = bool(groups)

        def invalidate(i):
            context.SetTime(t0 + (i + 1) * T)
            for group, value in groups:
                context.get_mutable_discrete_state(group).SetFromVector(value)
            for port, value in inputs:
                port.FixValue(context, value)

        def call(i):
            invalidate(i)
            for port in ports:
                port.Eval(context)
            if has_update:
                system.EvalUniquePeriodicDiscreteUpdate(context)
        return max(0.0, _time_calls(call, count, repeats) - _time_calls(invalidate, count, repeats))

    learned, lqr = handles.learned.impedance, handles.lqr.impedance
    costs = {
        "qlearning_block": per_tick(learned, ["interaction_force", "gain", "cost_to_go"]),
        "lqr_block": per_tick(lqr, ["interaction_force", "gain", "cost_to_go"]),
        "environment": per_tick(handles.learned.environment, ["next_position", "oracle", "parameters"]),
        "ik_reference": per_tick(handles.reference, ["reference", "next_reference"]),
        "dob_update": per_tick(handles.loops["dob"].controller, []),
        "pd_update": per_tick(handles.loops["pd"].controller, []),
        "interaction_torque": per_tick(handles.loops["dob"].interaction, ["generalized_force"]),
    }
    # the learner's math alone (one axis, one transition), without Drake
    learner = learned.learner
    state = learned.learner_states(learned.GetMyContextFromRoot(root))[0].copy()
    eta, eta_next = np.array([0.01, 0.05]), np.array([0.011, 0.05])
    costs["axis_learner_update_math"] = _time_calls(lambda i: learner.update(state, eta, 0.1, eta_next),
                                                    count, repeats)
    Wd, Ud = config.exosystem.Wd_matrix, config.exosystem.Ud_matrix
    costs["lqr_gain_math"] = _time_calls(
        lambda i: exogenous_lqr_gain(1.0 - T * 0.4 / (0.11 + 1e-6 * i), -T / (0.11 + 1e-6 * i), Wd, Ud,
                                     config.learner.S, config.learner.R, config.learner.gamma), count, repeats)
    return costs


def lmi_time(config, model, wbar, dbar, repeats) -> dict:
    values = []
    for _ in range(repeats):
        start = time.perf_counter()
        design_controller(config, model, wbar, dbar)
        values.append(time.perf_counter() - start)
    return summary(values)


def monte_carlo_time(runs: int, duration: float, workers: int) -> dict:
    """Wall seconds of ``scripts/robustness.py --runs R --duration D --workers W`` (a subprocess, so
    the spawn of the workers, imports and the CSV / figure writing are included)."""
    import os
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory() as out:
        env = {**os.environ, "MPLBACKEND": "Agg"}
        command = [sys.executable, str(ROOT / "scripts" / "robustness.py"), "--out", out, "--runs", str(runs),
                   "--duration", f"{duration:g}", "--workers", str(workers), "--quiet"]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        subprocess.run(command, check=True, env=env, cwd=str(ROOT), stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - start
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    # cpu_s: user + system seconds of the driver and its workers (on a shared machine the wall
    # time also holds the waits for a core; cpu_s / wall_s near the worker count means no wait)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"runs": runs, "duration_s": duration, "workers": workers, "wall_s": wall, "cpu_s": cpu}


def controller_tick(duration: float, wbar: float = 8.53, dbar: float = 0.395) -> dict:
    """``controller_tick_us``: the LCM controller diagram of the Panda alone, as
    ``scripts/panda_controller.py`` runs it (learned loop, smoother, IK, DOB, safety block, status
    decoding, command encoding; no LQR twin, which only serves the metrics;
    ``diagrams.wiring.lcm_controller``) per 10 ms tick of a lock-step run of ``duration`` s against
    the simulated station (``diagrams.run.lockstep``; the station is not counted): wall and CPU
    microseconds per tick, median, 99th percentile and max (tick 0 included), against the period."""
    config = robot_scenario("panda", duration=duration)
    robot = load_robot(config.robot)
    model = nominal_model_from_robot(robot, config.T)
    design = design_robot_controller(config, robot, model, wbar, dbar)
    step = lcm_episode(config, robot, design, model, "dob", duration, False, None, True, "benchmark")
    wall, cpu = 1e6 * np.asarray(step.tick_wall_s), 1e6 * np.asarray(step.tick_cpu_s)
    return {"median_us": float(np.median(wall)), "max_us": float(np.max(wall)), "cpu_median_us": float(np.median(cpu)),
            "cpu_max_us": float(np.max(cpu)), "p99_us": float(np.percentile(wall, 99)),
            "cpu_p99_us": float(np.percentile(cpu, 99)), "ticks": int(len(wall)),
            "period_us": 1e6 * config.T, "simulated_s": duration}


ROWS = ("full", "dob_only", "cartesian", "floor", "floor_dob_only", "floor_cartesian", "floor_trajectory",
        "floor_trajectory_dob_only", "controller_tick", "panda_full", "floor_panda_full", "panda_contact",
        "floor_panda_contact")
#: the Panda rows: name -> (mode, floor)
PANDA_ROWS = {"panda_full": ("paper", False), "floor_panda_full": ("paper", True),
              "panda_contact": ("contact", False), "floor_panda_contact": ("contact", True)}


def panda_rows(wanted: list[str], durations: dict, repeats: int, log) -> dict:
    """The Panda rows among ``wanted`` (:data:`PANDA_ROWS`), measured like the others (interleaved
    rounds, medians; monitor on for the live diagrams, off for the floors), each mode over its own
    ``durations[mode]`` [s]. One sector design serves both modes when their DOB inputs agree."""
    results, designs = {}, {}
    for mode in ("paper", "contact"):
        rows = [name for name in wanted if name in PANDA_ROWS and PANDA_ROWS[name][0] == mode]
        if not rows:
            continue
        config, robot, model, _ = setup = panda_setup(mode, durations[mode], designs)
        factories = {name: ((lambda floor=PANDA_ROWS[name][1]: build_panda_diagram(setup, mode, floor)),
                            not PANDA_ROWS[name][1]) for name in rows}
        results.update(measure(factories, config, durations[mode], repeats, warmup=min(1.0, durations[mode]), log=log))
        for name in rows:
            results[name]["python_blocks"] = count_python_blocks(factories[name][0]())
    return results


def panda_durations(args: argparse.Namespace, duration: float) -> dict:
    """Simulated seconds of the Panda rows per mode: the options, else ``duration`` with ``--quick`` or
    ``--duration``, else 130 s (paper: the ``--robot panda`` run) and 20 s (contact)."""
    short = args.quick or args.duration is not None
    return {"paper": args.panda_duration or (duration if short else 130.0),
            "contact": args.panda_contact_duration or (duration if short else 20.0)}


def panda_setup(mode: str, duration: float, designs: dict) -> tuple:
    """(config, robot, nominal model, design) of the Panda row of ``mode`` (``"paper"``: the default
    scenario of ``--robot panda``; ``"contact"``: its contact scenario) over ``duration`` [s], with the
    sector design at :data:`PANDA_BOUNDS` (the calibration runs are not part of a row), reused from
    ``designs`` when one was made for the same model and DOB inputs."""
    config = robot_scenario("panda", duration=duration) if mode == "paper" else robot_contact_scenario(
        "panda", duration=duration)
    robot = load_robot(config.robot)
    model = nominal_model_from_robot(robot, config.T)
    key = (config.dob.observer_pole, config.dob.solver, model.Phi.tobytes(), model.Gamma.tobytes())
    if key not in designs:
        designs[key] = design_robot_controller(config, robot, model, *PANDA_BOUNDS)
    return config, robot, model, designs[key]


def _rows(text: str) -> list[str]:
    """``--rows``: comma-separated names of :data:`ROWS`."""
    wanted = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in wanted if name not in ROWS]
    if unknown or not wanted:
        raise argparse.ArgumentTypeError(f"expected row names among {', '.join(ROWS)}, got {text!r}")
    return wanted


def parse_args(argv=None) -> argparse.Namespace:
    parser = cli.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="out", help="output directory (default out/)")
    parser.add_argument("--quick", action="store_true", help="reduced: 2 s simulated, 1 repeat (CI)")
    parser.add_argument("--duration", type=cli.positive_float, default=None, help="simulated seconds (default 251.4)")
    parser.add_argument("--repeats", type=cli.positive_int, default=None, help="repeats per row (default 3)")
    parser.add_argument("--wbar", type=cli.positive_float, default=1.0, help="DOB design bound wbar [N m] (default 1.0)")
    parser.add_argument("--dbar", type=cli.nonnegative_float, default=0.58,
                        help="DOB design bound dbar [N m] (default 0.58)")
    parser.add_argument("--mc-runs", type=cli.nonnegative_int, default=None,
                        help="Monte-Carlo row: runs of scripts/robustness.py (default 40, --quick 2; 0 skips it)")
    parser.add_argument("--mc-duration", type=cli.positive_float, default=None,
                        help="Monte-Carlo seconds per run (default 20, --quick 6)")
    parser.add_argument("--mc-workers", type=cli.positive_int, default=2, help="Monte-Carlo worker processes (default 2)")
    parser.add_argument("--rows", type=_rows, default=list(ROWS), help=f"comma-separated rows to run (default: all: "
                        f"{','.join(ROWS)})")
    parser.add_argument("--panda-duration", type=cli.positive_float, default=None,
                        help="simulated seconds of the panda_full rows (default 130, the --robot panda run; --quick or "
                             "--duration: that)")
    parser.add_argument("--panda-contact-duration", type=cli.positive_float, default=None,
                        help="simulated seconds of the panda_contact rows (default 20 of the run's 251.4; --quick or "
                             "--duration: that)")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    return parser.parse_args(argv)


def _progress(quiet: bool):
    """The progress printer: one line on stderr (nothing with ``--quiet``)."""
    return (lambda text: None) if quiet else (lambda text: print(text, file=sys.stderr, flush=True))


def main(argv=None) -> int:
    args = parse_args(argv)
    progress = _progress(args.quiet)
    duration = args.duration if args.duration is not None else (2.0 if args.quick else 251.4)
    repeats = args.repeats if args.repeats is not None else (1 if args.quick else 3)
    out = cli.make_output_directory(args.out)
    config = ScenarioConfig(duration=duration)
    print(f"benchmark: {duration:g} s simulated, {repeats} repeat(s), T = {config.T:g} s", flush=True)
    model = nominal_model(config)
    lmi = lmi_time(config, model, args.wbar, args.dbar, repeats)
    design = design_controller(config, model, args.wbar, args.dbar)
    factories = {
        "full": (lambda: build_full_diagram(config, design, model)[0], True),
        "dob_only": (lambda: build_full_diagram(config, design, model, ("dob",), include_lqr=False)[0], True),
        "cartesian": (lambda: build_cartesian_diagram(config)[0], True),
        "floor": (lambda: build_floor_diagram(config), False),
        "floor_dob_only": (lambda: build_floor_diagram(config, ("dob",), include_lqr=False), False),
        "floor_cartesian": (lambda: build_floor_diagram(config, joint=False), False),
    }
    wanted = args.rows
    torques, live_counts = None, None
    if any(name.startswith("floor_trajectory") for name in wanted):
        progress("  live run for the trajectory floor (torques of every loop)")
        torques, live_counts = live_torques(config, design, model, duration)
    factories["floor_trajectory"] = (lambda: build_floor_diagram(config, torques=torques), False)
    factories["floor_trajectory_dob_only"] = (
        lambda: build_floor_diagram(config, ("dob",), include_lqr=False, torques=torques), False)
    rows = {name: factories[name] for name in wanted if name != "controller_tick" and name not in PANDA_ROWS}
    results = measure(rows, config, duration, repeats, warmup=min(1.0, duration), log=progress)
    results.update(panda_rows(wanted, panda_durations(args, duration), repeats, progress))   # example-robot-data
    blocks = block_costs(config, design, model, count=200 if args.quick else 2000, repeats=max(3, repeats))
    mc_runs = args.mc_runs if args.mc_runs is not None else (2 if args.quick else 40)
    mc_duration = args.mc_duration if args.mc_duration is not None else (6.0 if args.quick else 20.0)
    monte_carlo = None
    if mc_runs > 0:
        progress(f"  monte_carlo: {mc_runs} runs x {mc_duration:g} s on {args.mc_workers} workers")
        monte_carlo = monte_carlo_time(mc_runs, mc_duration, args.mc_workers)
        progress(f"  monte_carlo {monte_carlo['wall_s']:8.1f} s")
    data = {**results,
            "duration_s": duration, "repeats": repeats, "quick": bool(args.quick),
            "blocks_us_per_call": blocks, "lmi_design_s": lmi["median"], "lmi_design_s_stats": lmi,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "monte_carlo": monte_carlo,
            "definitions": "docs/performance.md; full = build_full_diagram(ScenarioConfig()) with dob, no_dob, pd "
                           "and the LQR twin, RK3 accuracy 1e-6, DivergenceMonitor on; floor = same topology with "
                           "Drake systems in place of every Python block, no monitor"}
    pairs = (("full", "floor", "over_floor"), ("dob_only", "floor_dob_only", "over_floor"),
             ("cartesian", "floor_cartesian", "over_floor"), ("full", "floor_trajectory", "over_trajectory_floor"),
             ("dob_only", "floor_trajectory_dob_only", "over_trajectory_floor"),
             ("panda_full", "floor_panda_full", "over_floor"), ("panda_contact", "floor_panda_contact", "over_floor"))
    for name, floor, suffix in pairs:
        if name in results and floor in results:
            data[f"{name}_{suffix}"] = results[name]["wall_s"]["median"] / results[floor]["wall_s"]["median"]
    data["integrator_full_live_run"] = live_counts
    if "controller_tick" in wanted:   # the LCM controller of the Panda alone (needs example-robot-data)
        data["controller_tick_us"] = controller_tick(min(duration, 20.0))
    with open(out / "benchmark.json", "w", encoding="utf-8") as handle:
        json.dump(data, handle, indent=2)
    print()
    print("| row | wall median [s] (min-max) | simulated [s] | real-time factor | us / control step |")
    print("|---|---|---|---|---|")
    for name, row in results.items():
        w = row["wall_s"]
        print(f"| {name} | {w['median']:.3f} ({w['min']:.3f}-{w['max']:.3f}) | {row['simulated_s']:g} | "
              f"{row['real_time_factor']:.1f}x | {row['us_per_control_step']:.0f} |")
    for key in [key for key in data if key.endswith("over_floor") or key.endswith("over_trajectory_floor")]:
        print(f"{key}: {data[key]:.2f}")
    print("per-block cost [us per tick]: " + ", ".join(f"{k} {v:.1f}" for k, v in blocks.items()))
    if monte_carlo is not None:
        print(f"monte_carlo: {monte_carlo['runs']} runs x {monte_carlo['duration_s']:g} s on "
              f"{monte_carlo['workers']} workers: {monte_carlo['wall_s']:.1f} s wall, {monte_carlo['cpu_s']:.1f} s CPU")
    tick = data.get("controller_tick_us")
    if tick is not None:
        print(f"| controller_tick_us (LCM, Panda) | median {tick['median_us']:.0f}, max {tick['max_us']:.0f} "
              f"(CPU {tick['cpu_median_us']:.0f} / {tick['cpu_max_us']:.0f}) of {tick['period_us']:.0f} us |")
    print(f"LMI design: {lmi['median']:.3f} s (min {lmi['min']:.3f}, max {lmi['max']:.3f})")
    print(f"peak RSS: {data['peak_rss_mb']:.0f} MB")
    print(f"wrote {out / 'benchmark.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
