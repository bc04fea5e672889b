"""Contact mode's sampled model as a Drake block: the medium the oracle assumes, without an arm.

Per axis, at every sample k (period T): the tip reaches the reference the policy commands for the next
sample, ``x(k+1) = xr(k+1)``, and the medium's Kelvin-Voigt force averaged over the sample of linear motion
is (docs/theory.md §10, ``systems.contact_learning.contact_transition``)::

    f(k) = -(Ce(k) (x(k+1) - x(k)) / T + Ke(k) (x(k) + x(k+1)) / 2)

The contact mode's policy blocks (``systems.position_learner``) run on it as on the arm: the learner reads
x(k) and the force of the previous sample, f(k-1), what the averaging sensor reports at kT. Used by the
adaptation study (``diagrams/studies/adaptation_study.py``, docs/adaptation_study.md) to run the contact
learner and its oracle twin at the Panda medium's scale in seconds; the arm's lag, joint loop and force
estimate are absent by construction.

Ports (n axes): input ``next_reference`` xr(k+1) (n); outputs ``position`` x(k) (n, state),
``average_force`` f(k-1) (n, state; 0 at k = 0) and ``parameters`` [Ce(k)..., Ke(k)...] (2n).
"""
from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from systems.environment import Profile, sample_index
from systems.validation import require_finite, require_positive


class SampledContactMedium(LeafSystem):
    """The sampled contact model of ``profile`` at period ``T`` [s] with x(0) = ``x0`` [m] (one per axis)."""

    def __init__(self, profile: Profile, T: float, x0=(0.0,)):
        super().__init__()
        if not isinstance(profile, Profile):
            raise TypeError(f"profile must be a systems.environment.Profile, got {type(profile).__name__}")
        self.profile = profile
        self.T = float(require_positive("T", T))
        x0 = np.atleast_1d(require_finite("x0", x0)).astype(float)
        self.n_axes = n = x0.size
        self._reference = self.DeclareVectorInputPort("next_reference", n)
        self.DeclareDiscreteState(np.concatenate([x0, np.zeros(n)]))          # [x(k); f(k-1)]
        self.DeclarePeriodicDiscreteUpdateEvent(self.T, 0.0, self._update)
        self.DeclareVectorOutputPort("position", n, self._calc_position, prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("average_force", n, self._calc_force, prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("parameters", 2 * n, self._calc_parameters,
                                     prerequisites_of_calc={self.time_ticket()})

    def _medium(self, context: Context) -> tuple[tuple[float, ...], tuple[float, ...]]:
        return self.profile(sample_index(context.get_time(), self.T), self.n_axes)

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        values = context.get_discrete_state_vector().value()
        n = self.n_axes
        x = values[:n]
        following = self._reference.Eval(context)
        Ce, Ke = (np.asarray(v, dtype=float) for v in self._medium(context))
        force = -(Ce * (following - x) / self.T + Ke * (x + following) / 2.0)
        discrete_state.set_value(np.concatenate([following, force]))

    def _calc_position(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state_vector().value()[:self.n_axes])

    def _calc_force(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state_vector().value()[self.n_axes:])

    def _calc_parameters(self, context: Context, output: BasicVector) -> None:
        Ce, Ke = self._medium(context)
        output.SetFromVector(list(Ce) + list(Ke))


__all__ = ["SampledContactMedium"]
