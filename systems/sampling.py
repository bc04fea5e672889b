"""A sample-and-hold that keeps the error of an input it cannot evaluate (recordings, ``diagrams.run.replay``).

:class:`GuardedHold` samples its input at t = kT and holds it on [kT, (k+1)T), like Drake's
``ZeroOrderHold``, with one difference: when evaluating the input raises one of ``errors`` (e.g. the
IK of q_bar_r(k+1) on an unreachable target, ``systems.arm.UnreachableError``), the hold keeps the
previous value and stores the first such error with its time instead of stopping the simulation.
A recording can then go on as far as a run that never reads that input would go, and still know
where a run that reads it stops.
"""
from __future__ import annotations

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import Context, LeafSystem, State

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
