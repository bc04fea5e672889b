"""The Cartesian (impedance-learning) loop: exosystem -> impedance block <-> environment.

Within one tick k (docs/theory.md §8): the environment's state x(k) and the exosystem's sigma(k) feed the
impedance block, which commands fe(k); the environment's ``next_position`` x(k+1) follows by
direct feedthrough, and every block updates its discrete state at t = kT.

:func:`add_cartesian_loop` adds one loop to a builder (reused by the full diagram);
:func:`build_cartesian_diagram` builds the learned loop and its LQR twin side by side on the same
environment profile, the same exosystem and the same exploration sequence.
"""
from __future__ import annotations

from dataclasses import dataclass

from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from diagrams.config import CartesianConfig
from systems.environment import Environment, Profile
from systems.exosystem import ReferenceExosystem
from systems.impedance import FixedImpedance, LqrImpedance, QLearningImpedance, learned_impedance


@dataclass
class CartesianLoop:
    """Handles of one loop: its blocks and the loggers (one sample per period T)."""

    kind: str
    environment: Environment
    impedance: QLearningImpedance | FixedImpedance | LqrImpedance
    position_log: VectorLogSink
    force_log: VectorLogSink
    gain_log: VectorLogSink
    cost_to_go_log: VectorLogSink
    parameters_log: VectorLogSink


@dataclass
class CartesianHandles:
    exosystem: ReferenceExosystem
    sigma_log: VectorLogSink
    learned: CartesianLoop
    lqr: CartesianLoop | None


def add_exosystem(builder: DiagramBuilder, config: CartesianConfig) -> tuple[ReferenceExosystem, VectorLogSink]:
    exosystem = builder.AddNamedSystem("exosystem", ReferenceExosystem(config.exosystem, config.T))
    return exosystem, LogVectorOutput(exosystem.GetOutputPort("sigma"), builder, config.T)


def add_cartesian_loop(builder: DiagramBuilder, config: CartesianConfig, exosystem: ReferenceExosystem,
                       kind: str = "learned", log: bool = True, profile: Profile | None = None) -> CartesianLoop:
    """Add environment + impedance block (``kind`` = ``"learned"``: the block of ``learner.method``,
    :func:`systems.impedance.learned_impedance`; or ``"lqr"``) and their loggers. ``profile``: the environment's
    Ce(k), Ke(k) (default ``config.environment.profile()``; any :class:`systems.environment.Profile`)."""
    suffix = "" if kind == "learned" else "_lqr"
    profile = config.environment.profile() if profile is None else profile
    environment = builder.AddNamedSystem(f"environment{suffix}", Environment(profile, config.T, config.environment.x0))
    block = (learned_impedance if kind == "learned" else LqrImpedance)(config.exosystem, config.learner,
                                                                       config.exploration, config.T)
    impedance = builder.AddNamedSystem("qlearning_impedance" if kind == "learned" else "lqr_impedance", block)
    builder.Connect(environment.GetOutputPort("position"), impedance.GetInputPort("position"))
    builder.Connect(exosystem.GetOutputPort("sigma"), impedance.GetInputPort("sigma"))
    builder.Connect(impedance.GetOutputPort("interaction_force"), environment.GetInputPort("interaction_force"))
    if kind == "lqr":
        builder.Connect(environment.GetOutputPort("oracle"), impedance.GetInputPort("oracle"))
    period = config.T if log else 1e9
    return CartesianLoop(
        kind=kind, environment=environment, impedance=impedance,
        position_log=LogVectorOutput(environment.GetOutputPort("position"), builder, period),
        force_log=LogVectorOutput(impedance.GetOutputPort("interaction_force"), builder, period),
        gain_log=LogVectorOutput(impedance.GetOutputPort("gain"), builder, period),
        cost_to_go_log=LogVectorOutput(impedance.GetOutputPort("cost_to_go"), builder, period),
        parameters_log=LogVectorOutput(environment.GetOutputPort("parameters"), builder, period),
    )


def build_cartesian_diagram(config: CartesianConfig | None = None, include_lqr: bool = True,
                            profile: Profile | None = None) -> tuple[Diagram, CartesianHandles]:
    """The learned Cartesian loop (and its LQR twin) as one diagram, with the handles to read logs
    (``profile``: see :func:`add_cartesian_loop`)."""
    config = config if config is not None else CartesianConfig()
    builder = DiagramBuilder()
    exosystem, sigma_log = add_exosystem(builder, config)
    learned = add_cartesian_loop(builder, config, exosystem, "learned", profile=profile)
    lqr = add_cartesian_loop(builder, config, exosystem, "lqr", profile=profile) if include_lqr else None
    diagram = builder.Build()
    diagram.set_name("cartesian_impedance_learning")
    return diagram, CartesianHandles(exosystem, sigma_log, learned, lqr)
