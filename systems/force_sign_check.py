"""Contact mode's start-up check of the force's sign (docs/hardware.md, "The sign check").

While the tool enters the medium, the force the controller reads from the status must *oppose* the
penetration: a Kelvin-Voigt medium pushes back, f = -(Ke x + Ce xdot) (``systems.contact_medium``), so
every change of force from the start opposes the change of penetration. A ``joint_torque_external`` read
with the wrong sign (Drake's manipulation/README: the Panda's is negated in the LCM messages) gives a
force along the penetration, which the learner would fit as a negative stiffness and the feed-forward
would add to the push. Per learned axis, over the samples 1 <= k with kT < ``window_s``::

    K_apparent = - sum_k (f(k) - f(1)) (x(k) - x(1)) / sum_k (x(k) - x(1))^2     [N/m]

The reference is sample 1, the first reading of the arm at rest: a joint-torque estimate is an average
over the previous sample, so sample 0 has none (the station publishes 0 there, a robot its filtered
estimate), and by T the tool has moved microns. The force's offset (e.g. an unmodelled payload's weight
in the estimate, -11 N on z in the Panda scenario) cancels in f - f(1); the medium's damping adds to
K_apparent while the tool moves in. Measured on the 2 s Panda contact lock-step (seed 0): K_apparent =
230 / 405 / 810 N/m on x / y / z (Ke = 500 N/m), the negatives with the wrong sign. The check passes when every axis that
moved at least ``min_travel_m`` has K_apparent > 0 and at least one axis moved; otherwise, at the first
sample at or after ``window_s``, the block requests the stop ``systems.panda_stops.FORCE_SIGN``
(``ForceSignError``). The learner's policy starts using its force fit after its warm-up
(``contact.warmup_steps``), which the scenario check keeps after the window.

Plain numpy: :func:`apparent_stiffness`, :func:`force_sign_problem`; :class:`ForceSignCheck` is the block.
"""
from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from systems.contact_learning import AXIS_NAMES
from systems.panda_stops import FORCE_SIGN
from systems.validation import require_positive

_FIELDS = ("x0", "f0", "S", "Q", "travel")   # per axis, in this order


def apparent_stiffness(S: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """-S / Q per axis [N/m] (nan where Q = 0: the axis did not move)."""
    S, Q = np.asarray(S, dtype=float), np.asarray(Q, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(Q > 0, -S / np.where(Q > 0, Q, 1.0), np.nan)


def force_sign_problem(stiffness: np.ndarray, travel: np.ndarray, min_travel_m: float, axes) -> str | None:
    """Why the force does not oppose the penetration (None: it does), from K_apparent and the largest
    |x - x(0)| per axis [m]."""
    moved = np.asarray(travel, dtype=float) >= min_travel_m
    if not np.any(moved):
        return (f"the tool moved less than hardware.force_sign_min_travel_m = {min_travel_m:g} m into the medium "
                f"on every axis (largest {float(np.max(travel)):.2e} m): no force to check the sign of")
    wrong = [i for i in np.flatnonzero(moved) if not stiffness[i] > 0]
    if not wrong:
        return None
    parts = ", ".join(f"axis {axes[i]}: {stiffness[i]:+.4g} N/m" for i in wrong)
    return (f"the force read from joint_torque_external does not oppose the penetration ({parts}; expected "
            f"> 0): check hardware.external_torque_sign against the driver's convention")


class ForceSignCheck(LeafSystem):
    """Inputs ``penetration`` x (n_a) [m] and ``force`` f (n_a) [N] (the learned axes, as the learner
    reads them); outputs ``stop_request`` (1: ``FORCE_SIGN`` once the check failed, else 0) and
    ``apparent_stiffness`` (n_a) [N/m] (module docstring). Discrete state (period ``T``): per axis
    [x(0), f(0), S, Q, travel], then [samples, decided, failed]."""

    def __init__(self, n_axes: int, T: float, window_s: float, min_travel_m: float, axes=AXIS_NAMES):
        super().__init__()
        self.n = int(n_axes)
        self.T = float(require_positive("T", T))
        self.window_s = float(require_positive("hardware.force_sign_check_s", window_s))
        self.min_travel_m = float(require_positive("hardware.force_sign_min_travel_m", min_travel_m))
        self.axes = tuple(axes)[:self.n] if len(tuple(axes)) >= self.n else tuple(AXIS_NAMES[:self.n])
        self._x = self.DeclareVectorInputPort("penetration", self.n)
        self._f = self.DeclareVectorInputPort("force", self.n)
        self._state = self.DeclareDiscreteState(np.zeros(len(_FIELDS) * self.n + 3))
        self.DeclarePeriodicDiscreteUpdateEvent(self.T, 0.0, self._update)
        self.DeclareVectorOutputPort("stop_request", 1, self._calc_request, prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("apparent_stiffness", self.n, self._calc_stiffness,
                                     prerequisites_of_calc={self.xd_ticket()})

    def _field(self, x: np.ndarray, name: str) -> np.ndarray:
        i = _FIELDS.index(name)
        return x[i * self.n:(i + 1) * self.n]

    def problem(self, context: Context) -> str | None:
        """The verdict's text from this block's ``context`` (None before the decision or when it passed)."""
        x = context.get_discrete_state(self._state).value()
        if x[-1] < 0.5:
            return None
        return force_sign_problem(apparent_stiffness(self._field(x, "S"), self._field(x, "Q")),
                                  self._field(x, "travel"), self.min_travel_m, self.axes)

    def _calc_request(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector([float(FORCE_SIGN) if context.get_discrete_state(self._state).value()[-1] > 0.5 else 0.0])

    def _calc_stiffness(self, context: Context, output: BasicVector) -> None:
        x = context.get_discrete_state(self._state).value()
        output.SetFromVector(apparent_stiffness(self._field(x, "S"), self._field(x, "Q")))

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        x = context.get_discrete_state(self._state).value().copy()
        samples, decided = x[-3], x[-2]
        if decided > 0.5:
            return
        n = self.n
        position, force = np.asarray(self._x.Eval(context), float), np.asarray(self._f.Eval(context), float)
        if context.get_time() >= self.window_s - 1e-9:
            stiffness = apparent_stiffness(self._field(x, "S"), self._field(x, "Q"))
            failed = force_sign_problem(stiffness, self._field(x, "travel"), self.min_travel_m, self.axes) is not None
            x[-2], x[-1] = 1.0, float(failed)
        elif context.get_time() >= self.T - 1e-9:   # from sample 1 on (module docstring)
            if samples == 0:
                x[0:n], x[n:2 * n] = position, force
            dx, df = position - x[0:n], force - x[n:2 * n]
            x[2 * n:3 * n] += df * dx
            x[3 * n:4 * n] += dx * dx
            x[4 * n:5 * n] = np.maximum(x[4 * n:5 * n], np.abs(dx))
            x[-3] = samples + 1
        discrete_state.set_value(self._state, x)
