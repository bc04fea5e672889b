"""A sample-and-hold that keeps the error of an input it cannot evaluate (recordings, ``diagrams.run.replay``).

:class:`GuardedHold` samples its input at t = kT and holds it on [kT, (k+1)T), like Drake's
``ZeroOrderHold``, with one difference: when evaluating the input raises one of ``errors`` (e.g. the
IK of q_bar_r(k+1) on an unreachable target, ``systems.arm.UnreachableError``), the hold keeps the
previous value and stores the first such error with its time instead of stopping the simulation.
A recording can then go on as far as a run that never reads that input would go, and still know
where a run that reads it stops.

:class:`ContextSeed` makes a seeded block's seed part of the context, so Drake's randomness
(``System.SetRandomContext``, ``Simulator`` with a random context, ``MonteCarloSimulation``) varies
it. Python cannot override ``SetRandomState`` / ``SetRandomParameters`` in pydrake 1.51 (the
``LeafSystem`` trampoline forwards neither), so the randomness comes from Drake's own
``RandomSource`` (uniform, one output, sampling interval ``SEED_DRAW_INTERVAL``): its state is
reseeded from the ``RandomGenerator`` by ``SetRandomContext`` and reset to its fixed default seed by
``SetDefaultContext``. The block latches the source's draw in an initialization event (the
``Simulator``'s ``Initialize``, before the source's own periodic redraw at t = 0) and maps it to a
sequence key (:func:`seed_key`): the source's default draw gives
``(seed,)``, the constructor's seed exactly as before; any other draw gives ``(seed, bits)``.
"""
from __future__ import annotations

import numpy as np
from pydrake.common import RandomDistribution
from pydrake.common.value import AbstractValue, Value
from pydrake.systems.framework import (Context, Diagram, DiagramBuilder, DiscreteValues, LeafSystem, State,
                                       ValueProducer)
from pydrake.systems.primitives import RandomSource

from systems.validation import require_positive


class GuardedHold(LeafSystem):
    """Input ``u`` (size) sampled at kT (offset 0, period ``T`` [s]); output ``y`` = u(k) on
    [kT, (k+1)T) (a state output: at t = kT it shows the sample of (k-1)T, as a ``ZeroOrderHold``).
    State: the held value (discrete) and ``(time [s], error)`` of the first failed sample or None
    (abstract), read with :meth:`failure`. ``errors``: the exception classes kept; others propagate."""

    def __init__(self, size: int, T: float, errors: tuple[type[BaseException], ...]):
        super().__init__()
        self.T = float(require_positive("T", T))
        self.errors = tuple(errors)
        self._input = self.DeclareVectorInputPort("u", int(size))
        self._held = self.DeclareDiscreteState(int(size))
        self._failure = self.DeclareAbstractState(Value[object](None))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.T, 0.0, self._sample)
        self.DeclareStateOutputPort("y", self._held)

    def failure(self, context: Context) -> tuple[float, BaseException] | None:
        """The first ``(time, error)`` the input raised, or None (``context``: this system's)."""
        return context.get_abstract_state(self._failure).get_value()

    def _sample(self, context: Context, state: State) -> None:
        try:
            value = np.array(self._input.Eval(context))
        except self.errors as error:
            if self.failure(context) is None:
                state.get_mutable_abstract_state(self._failure).set_value((context.get_time(), error))
            return
        state.get_mutable_discrete_state(self._held).set_value(value)


SEED_DRAW_INTERVAL = 1e30   # [s] the seed source's sampling interval: one draw at t = 0, the next never reached


def seed_key(seed: int, draw: float, default_draw: float) -> tuple[int, ...]:
    """Key of a seeded sequence: ``(seed,)`` when ``draw`` is the seed source's default draw (a default
    context: the constructor's seed), else ``(seed, floor(draw 2^53))`` (a context randomised by Drake;
    a RandomGenerator seed reproduces the default draw with probability ~2^-32)."""
    if draw == default_draw:
        return (int(seed),)
    return (int(seed), int(draw * 2.0 ** 53))


def seed_source() -> RandomSource:
    """Drake's ``RandomSource`` (uniform on [0, 1), one output) that carries a block's randomness."""
    return RandomSource(RandomDistribution.kUniform, 1, SEED_DRAW_INTERVAL)


def default_draw(source: RandomSource) -> float:
    """The draw ``source`` shows in a default context (its fixed default seed)."""
    return float(source.get_output_port(0).Eval(source.CreateDefaultContext())[0])


class ContextSeed:
    """The seed of a block's random sequence, per context (see the module docstring).

    Declares on ``system``: the input ``seed_draw`` (1; from :func:`seed_source`), a discrete state
    group ``[draw, latched]`` set by an initialization discrete-update event, and the cache entry
    ``sequence_key`` (:func:`seed_key` of the draw in use). Before the initialization (a context
    evaluated outside a ``Simulator``) the source's current draw is used: the same value, since the
    source redraws only at its periodic update at t = 0, which follows the initialization.
    ``seed``: the constructor's seed; ``default_draw_value``: the source's draw in a default context
    (:func:`default_draw`).
    """

    def __init__(self, system: LeafSystem, seed: int, default_draw_value: float):
        self.seed = int(seed)
        self.default_draw = float(default_draw_value)
        self.input = system.DeclareVectorInputPort("seed_draw", 1)
        self.state = system.DeclareDiscreteState(2)
        system.DeclareInitializationDiscreteUpdateEvent(self._latch)
        self.entry = system.DeclareCacheEntry(
            "sequence_key", ValueProducer(allocate=lambda: AbstractValue.Make((self.seed,)), calc=self._calc_key),
            prerequisites_of_calc={system.discrete_state_ticket(self.state), self.input.ticket()})

    def tickets(self) -> set:
        """The prerequisites of anything that reads :meth:`key`."""
        return {self.entry.ticket()}

    def draw(self, context: Context) -> float:
        """The latched draw, or the source's current one before the initialization event."""
        latched = context.get_discrete_state(self.state).value()
        return float(latched[0]) if latched[1] > 0.5 else float(self.input.Eval(context)[0])

    def key(self, context: Context) -> tuple[int, ...]:
        """The sequence key in ``context`` (cached per context)."""
        return self.entry.Eval(context)

    def _latch(self, context: Context, discrete_state: DiscreteValues) -> None:
        """Keep the draw of this run (initialization event)."""
        discrete_state.set_value(self.state, np.array([self.draw(context), 1.0]))

    def _calc_key(self, context: Context, value: AbstractValue) -> None:
        value.set_value(seed_key(self.seed, self.draw(context), self.default_draw))


def build_seeded(diagram: Diagram, make_core, inputs: tuple[str, ...], outputs: tuple[str, ...],
                 name: str = "core", wire=None) -> LeafSystem:
    """Build ``diagram`` as a seeded block and its seed source: ``make_core(default_draw)`` makes the
    leaf block ``name`` (with a :class:`ContextSeed`, for that source's default draw), whose input
    ``seed_draw`` the source's output feeds; the block's ``inputs`` and ``outputs`` are exported under
    their own names. Returns the leaf block (every noisy block of ``systems/`` is built so: the force
    sensors, ``systems.force_estimate.JointTorqueForceEstimate``).

    ``wire(builder, core)``, when given, adds the block's Drake-side systems (e.g. an ``Integrator``
    feeding the core) and returns {exported input name: [input ports]}: those names are exported to
    the listed ports (fanned out) instead of the core's port of that name."""
    builder = DiagramBuilder()
    source = builder.AddNamedSystem("seed_draw", seed_source())
    core = builder.AddNamedSystem(name, make_core(default_draw(source)))
    builder.Connect(source.get_output_port(0), core.GetInputPort("seed_draw"))
    targets = wire(builder, core) if wire is not None else {}
    for name in inputs:
        ports = targets.get(name) or [core.GetInputPort(name)]
        index = builder.ExportInput(ports[0], name)
        for port in ports[1:]:
            builder.ConnectInput(index, port)
    for name in outputs:
        builder.ExportOutput(core.GetOutputPort(name), name)
    builder.BuildInto(diagram)
    return core
