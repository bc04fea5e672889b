"""Physical damping-stiffness environment of contact mode: a force of the plant (docs/theory.md §10).

Per Cartesian axis i the tip is held by a Kelvin-Voigt element at the rest point p_rest::

    f_i = -(Ce_i(k) xdot_i + Ke_i(k) x_i),     x = p_tip(q) - p_rest,   xdot = J(q) v

evaluated from the plant's own state at every integrator stage (not a held signal), with the
profile (Ce, Ke) of ``systems.environment`` (eq. 69 default, constant, step, callable) piecewise
constant over each sample k = floor(t / T). The plant receives ``J(q)^T f`` on its applied
generalised-force input; the controllers only see a force sensor
(:class:`systems.sensors.AveragingForceSensor`).

Unlike the paper's cascade (``systems.environment.Environment``, a discrete system driven by the
force the learner commands) nothing here is commanded: the arm moves and the environment pushes back.
"""
from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, LeafSystem, ValueProducer

from systems.arm import forward_kinematics, tip_jacobian, tip_jacobian_rows
from systems.environment import Profile, SinusoidProfile, sample_index
from systems.validation import require_positive, require_shape


def kelvin_voigt_force(x, xdot, Ce, Ke) -> np.ndarray:
    """``f = -(Ce xdot + Ke x)`` per axis [N] (x [m], xdot [m/s], Ce [N s/m], Ke [N/m])."""
    return -(np.asarray(Ce, float) * np.asarray(xdot, float) + np.asarray(Ke, float) * np.asarray(x, float))


class ContactEnvironment(LeafSystem):
    """Kelvin-Voigt contact at ``p_rest`` acting on the tip of a planar arm.

    Args:
        profile: Ce(k), Ke(k) per axis (:class:`systems.environment.Profile`; default eq. 69).
        T: sample period of the profile [s].
        p_rest: rest point in world x-y [m], (2,).
        lengths: link lengths of the (true) arm [m], for the tip position and Jacobian.

    Input ``state`` (plant state [q; v], 2n). Outputs (all from the state at the current time):
    ``generalized_force`` J(q)^T f (n) [N m] for the plant, ``force`` f (2) [N], ``penetration``
    x (2) [m], ``tip_velocity`` xdot (2) [m/s], ``parameters`` [Ce..., Ke...] (4) of the current sample.
    """

    def __init__(self, profile: Profile | None = None, T: float = 0.01, p_rest=(0.0, 0.0),
                 lengths=(0.2, 0.2)):
        super().__init__()
        self.profile = profile if profile is not None else SinusoidProfile()
        if not isinstance(self.profile, Profile):
            raise TypeError(f"profile must be a systems.environment.Profile, got {type(self.profile).__name__}")
        self.T = float(require_positive("T", T))
        self.p_rest = require_shape("p_rest", p_rest, (2,)).copy()
        lengths = require_positive("lengths", lengths)
        if lengths.ndim != 1 or lengths.size < 1:
            raise ValueError(f"lengths must be a vector of link lengths, got shape {lengths.shape}")
        self.lengths = tuple(float(v) for v in lengths)
        self.n = n = len(self.lengths)
        self._state = self.DeclareVectorInputPort("state", 2 * n)
        # Drake cache entries (per context, thread-safe): (Ce, Ke) of the sample k = floor(t / T), and the
        # contact force with its generalised force, computed once per (time, state) for both outputs and
        # every integrator stage.
        self._sample_parameters = self.DeclareCacheEntry(
            "sample_parameters", ValueProducer(allocate=lambda: AbstractValue.Make(((), ())),
                                               calc=self._calc_sample_parameters),
            prerequisites_of_calc={self.time_ticket()})
        tickets = {self._state.ticket(), self.time_ticket()}
        self._contact_entry = self.DeclareCacheEntry(
            "contact", ValueProducer(allocate=lambda: AbstractValue.Make(([], [])), calc=self._calc_contact),
            prerequisites_of_calc=tickets)
        self.DeclareVectorOutputPort("generalized_force", n, self._calc_generalized, prerequisites_of_calc=tickets)
        self.DeclareVectorOutputPort("force", 2, self._calc_force, prerequisites_of_calc=tickets)
        self.DeclareVectorOutputPort("penetration", 2, self._calc_penetration,
                                     prerequisites_of_calc={self._state.ticket()})
        self.DeclareVectorOutputPort("tip_velocity", 2, self._calc_velocity,
                                     prerequisites_of_calc={self._state.ticket()})
        self.DeclareVectorOutputPort("parameters", 4, self._calc_parameters,
                                     prerequisites_of_calc={self.time_ticket()})

    def parameters(self, k: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(Ce, Ke) of sample k per axis (a pure function of k; the block reads it through its
        ``sample_parameters`` cache entry)."""
        Ce, Ke = self.profile(k, 2)
        if not all(c > 0 and math.isfinite(c) for c in Ce):
            raise ValueError(f"environment profile: Ce must be > 0, got {Ce} at sample k = {k}")
        return tuple(Ce), tuple(Ke)

    def kinematics(self, state) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, xdot, J) from a plant state [q; v] (closed-form FK and Jacobian of ``systems.arm``)."""
        q, v = state[:self.n], state[self.n:]
        J = tip_jacobian(q, self.lengths)
        return forward_kinematics(q, self.lengths) - self.p_rest, J @ v, J

    def _calc_sample_parameters(self, context: Context, value: AbstractValue) -> None:
        value.set_value(self.parameters(sample_index(context.get_time(), self.T)))

    def _calc_contact(self, context: Context, value: AbstractValue) -> None:
        """(f, J^T f) as plain floats (cache entry ``contact``): the Kelvin-Voigt force of
        :func:`kelvin_voigt_force` with J from :func:`systems.arm.tip_jacobian_rows` and the tip from
        :func:`systems.arm.forward_kinematics` (``tests/test_contact_physics.py`` checks them against the plant)."""
        state = self._state.Eval(context).tolist()
        Ce, Ke = self._sample_parameters.Eval(context)
        n = self.n
        q, v = state[:n], state[n:]
        row_x, row_y = tip_jacobian_rows(q, self.lengths)
        tip = forward_kinematics(q, self.lengths)
        vx = sum(a * b for a, b in zip(row_x, v))
        vy = sum(a * b for a, b in zip(row_y, v))
        fx = -(Ce[0] * vx + Ke[0] * (float(tip[0]) - self.p_rest[0]))
        fy = -(Ce[1] * vy + Ke[1] * (float(tip[1]) - self.p_rest[1]))
        value.set_value(([fx, fy], [row_x[i] * fx + row_y[i] * fy for i in range(n)]))

    def _calc_generalized(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._contact_entry.Eval(context)[1])

    def _calc_force(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._contact_entry.Eval(context)[0])

    def _calc_penetration(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self.kinematics(self._state.Eval(context))[0])

    def _calc_velocity(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self.kinematics(self._state.Eval(context))[1])

    def _calc_parameters(self, context: Context, output: BasicVector) -> None:
        Ce, Ke = self._sample_parameters.Eval(context)
        output.SetFromVector(list(Ce) + list(Ke))
