"""Time-varying damping-stiffness environment, eq. (1), (2) and (69).

Per Cartesian axis i (axes are independent) a Kelvin-Voigt body
``Ce_i(k) xdot_i + Ke_i(k) x_i = -fe_i``, where ``x = p_tip - p_rest`` is the environment-frame
coordinate [m] and ``fe`` [N] the force the environment exerts on the end effector. Its Euler
discretisation with period ``T`` is eq. (1)::

    x(k+1) = Ae(k) x(k) + Be(k) fe(k),   Ae = 1 - T Ke / Ce,   Be = -T / Ce

Eq. (69) is the default profile: ``Ke = 0.4`` N/m, ``Ce(k) = 0.1 (sin(5e-4 k) + 1.1)`` N s/m.

The math (profiles, :func:`discrete_matrices`) is plain Python; :class:`Environment` is the Drake
block. ``Ae(k), Be(k)`` leave the block only through its ``oracle`` port (LQR baseline, evaluation),
never towards the learner.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem, ValueProducer

from systems.validation import require_finite, require_positive


# ----------------------------------------------------------------------------------------------
# Profiles Ce(k), Ke(k): callables k -> (Ce, Ke) with one value per axis.
# ----------------------------------------------------------------------------------------------
class Profile:
    """Base class: ``profile(k, n_axes) -> (Ce, Ke)`` as tuples of floats (N s/m, N/m)."""

    def __call__(self, k: int, n_axes: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
        raise NotImplementedError

    def describe(self) -> dict:
        return {"kind": type(self).__name__}


def _per_axis(name: str, value: float | tuple, n_axes: int) -> tuple[float, ...]:
    if isinstance(value, (int, float)):
        return (float(value),) * n_axes
    values = tuple(float(v) for v in value)
    if len(values) != n_axes:
        raise ValueError(f"{name} must have one value per axis ({n_axes}), got {len(values)}")
    return values


@dataclass(frozen=True)
class SinusoidProfile(Profile):
    """Eq. (69): ``Ce(k) = Ce_offset + Ce_amplitude sin(Ce_rate k)``, constant ``Ke``.

    ``Ce_rate`` is in rad per sample. Scalars apply to every axis; tuples give one value per axis.
    """

    Ce_offset: float | tuple = 0.11
    Ce_amplitude: float | tuple = 0.1
    Ce_rate: float = 5e-4
    Ke: float | tuple = 0.4

    def __post_init__(self) -> None:
        offset = np.atleast_1d(require_finite("environment.Ce_offset", self.Ce_offset))
        amplitude = np.atleast_1d(require_finite("environment.Ce_amplitude", self.Ce_amplitude))
        require_finite("environment.Ce_rate", self.Ce_rate)
        require_positive("environment.Ke", self.Ke)
        minimum = offset - np.abs(amplitude)
        if np.any(minimum <= 0):
            raise ValueError(
                "environment.Ce_offset - |environment.Ce_amplitude| must be > 0 (damping Ce must stay "
                f"positive), got Ce_offset={self.Ce_offset}, Ce_amplitude={self.Ce_amplitude}"
            )

    def __call__(self, k: int, n_axes: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
        s = math.sin(self.Ce_rate * k)
        offset = _per_axis("environment.Ce_offset", self.Ce_offset, n_axes)
        amplitude = _per_axis("environment.Ce_amplitude", self.Ce_amplitude, n_axes)
        Ce = tuple(o + a * s for o, a in zip(offset, amplitude))
        return Ce, _per_axis("environment.Ke", self.Ke, n_axes)

    def describe(self) -> dict:
        return {"kind": "sinusoid", "Ce_offset": self.Ce_offset, "Ce_amplitude": self.Ce_amplitude,
                "Ce_rate": self.Ce_rate, "Ke": self.Ke}


@dataclass(frozen=True)
class ConstantProfile(Profile):
    """Frozen environment: constant ``Ce`` and ``Ke``."""

    Ce: float | tuple = 0.11
    Ke: float | tuple = 0.4

    def __post_init__(self) -> None:
        require_positive("environment.Ce", self.Ce)
        require_positive("environment.Ke", self.Ke)

    def __call__(self, k: int, n_axes: int):
        return _per_axis("environment.Ce", self.Ce, n_axes), _per_axis("environment.Ke", self.Ke, n_axes)

    def describe(self) -> dict:
        return {"kind": "constant", "Ce": self.Ce, "Ke": self.Ke}


@dataclass(frozen=True)
class StepProfile(Profile):
    """Step change at sample ``step_k``: (Ce_before, Ke_before) -> (Ce_after, Ke_after)."""

    step_k: int = 5000
    Ce_before: float | tuple = 0.11
    Ke_before: float | tuple = 0.4
    Ce_after: float | tuple = 0.11
    Ke_after: float | tuple = 1.2

    def __post_init__(self) -> None:
        if int(self.step_k) < 0:
            raise ValueError(f"environment.step_k must be >= 0, got {self.step_k}")
        for name in ("Ce_before", "Ke_before", "Ce_after", "Ke_after"):
            require_positive(f"environment.{name}", getattr(self, name))

    def __call__(self, k: int, n_axes: int):
        if k < self.step_k:
            return _per_axis("Ce_before", self.Ce_before, n_axes), _per_axis("Ke_before", self.Ke_before, n_axes)
        return _per_axis("Ce_after", self.Ce_after, n_axes), _per_axis("Ke_after", self.Ke_after, n_axes)

    def describe(self) -> dict:
        return {"kind": "step", "step_k": self.step_k, "Ce_before": self.Ce_before, "Ke_before": self.Ke_before,
                "Ce_after": self.Ce_after, "Ke_after": self.Ke_after}


@dataclass(frozen=True)
class AlternatingProfile(Profile):
    """A tool moving between two materials: (Ce_a, Ke_a) on samples [0, step_k), (Ce_b, Ke_b) on
    [step_k, 2 step_k), then again a, b, ... (segments of ``step_k`` samples; docs/adaptation_study.md)."""

    step_k: int = 3000
    Ce_a: float | tuple = 10.0
    Ke_a: float | tuple = 500.0
    Ce_b: float | tuple = 10.0
    Ke_b: float | tuple = 5000.0

    def __post_init__(self) -> None:
        if int(self.step_k) < 1:
            raise ValueError(f"environment.step_k must be >= 1 (samples per material), got {self.step_k}")
        for name in ("Ce_a", "Ke_a", "Ce_b", "Ke_b"):
            require_positive(f"environment.{name}", getattr(self, name))

    def __call__(self, k: int, n_axes: int):
        if (int(k) // int(self.step_k)) % 2 == 0:
            return _per_axis("Ce_a", self.Ce_a, n_axes), _per_axis("Ke_a", self.Ke_a, n_axes)
        return _per_axis("Ce_b", self.Ce_b, n_axes), _per_axis("Ke_b", self.Ke_b, n_axes)

    def describe(self) -> dict:
        return {"kind": "alternating", "step_k": self.step_k, "Ce_a": self.Ce_a, "Ke_a": self.Ke_a,
                "Ce_b": self.Ce_b, "Ke_b": self.Ke_b}


class CallableProfile(Profile):
    """Any user function ``f(k) -> (Ce, Ke)`` (scalars or one value per axis)."""

    def __init__(self, function: Callable[[int], tuple]):
        if not callable(function):
            raise TypeError(f"environment profile must be callable, got {type(function).__name__}")
        self.function = function

    def __call__(self, k: int, n_axes: int):
        Ce, Ke = self.function(k)
        Ce, Ke = _per_axis("Ce", Ce, n_axes), _per_axis("Ke", Ke, n_axes)
        if not all(c > 0 and math.isfinite(c) for c in Ce) or not all(math.isfinite(s) and s >= 0 for s in Ke):
            raise ValueError(f"environment profile returned invalid Ce={Ce}, Ke={Ke} at sample k={k}; "
                             "expected finite Ce > 0 and Ke >= 0")
        return Ce, Ke

    def describe(self) -> dict:
        return {"kind": "callable", "function": getattr(self.function, "__name__", repr(self.function))}


def discrete_matrices(Ce: float, Ke: float, T: float) -> tuple[float, float]:
    """Eq. (1): ``Ae = 1 - T Ke / Ce``, ``Be = -T / Ce`` (scalars, one axis)."""
    return 1.0 - T * Ke / Ce, -T / Ce


def sample_index(time: float, T: float) -> int:
    """Index k of the sample period [kT, (k+1)T) that contains ``time`` (robust to round-off at kT).

    Outputs that depend on k are therefore held between samples (zero-order hold), which matters
    for the continuous plant that sees the interaction force between controller ticks.
    """
    return int(math.floor(time / T + 1e-6))


# ----------------------------------------------------------------------------------------------
# Drake block
# ----------------------------------------------------------------------------------------------
class Environment(LeafSystem):
    """Discrete damping-stiffness environment with period ``T``.

    Input ``interaction_force`` fe(k) [N] (n_axes). Outputs: ``position`` x(k) [m] (state),
    ``next_position`` x(k+1) = Ae x + Be fe (direct feedthrough from the force), ``oracle``
    [Ae(k)..., Be(k)...] (2 n_axes) and ``parameters`` [Ce(k)..., Ke(k)...] (2 n_axes).
    """

    def __init__(self, profile: Profile | None = None, T: float = 0.01, x0: tuple = (0.0, 0.0)):
        super().__init__()
        self.profile = profile if profile is not None else SinusoidProfile()
        if not isinstance(self.profile, Profile):
            raise TypeError(f"profile must be a systems.environment.Profile, got {type(self.profile).__name__}")
        self.T = float(require_positive("T", T))
        x0 = np.atleast_1d(require_finite("x0", x0))
        if x0.ndim != 1:
            raise ValueError(f"x0 must be a vector (one entry per axis), got shape {x0.shape}")
        self.n_axes = n = x0.size
        self._force = self.DeclareVectorInputPort("interaction_force", n)
        state = self.DeclareDiscreteState(x0)
        self.DeclarePeriodicDiscreteUpdateEvent(self.T, 0.0, self._update)
        self.DeclareStateOutputPort("position", state)
        # Drake cache entry (per context): Ae(k), Be(k) and [Ce, Ke] of the sample k = floor(t / T),
        # evaluated once per tick for next_position, oracle and parameters.
        self._sample = self.DeclareCacheEntry(
            "sample_matrices", ValueProducer(allocate=lambda: AbstractValue.Make(([], [], [])),
                                             calc=self._calc_sample),
            prerequisites_of_calc={self.time_ticket()})
        self._next_out = self.DeclareVectorOutputPort(
            "next_position", n, self._calc_next_position,
            prerequisites_of_calc={self.xd_ticket(), self.time_ticket(), self._force.ticket()})
        self.DeclareVectorOutputPort("oracle", 2 * n, self._calc_oracle,
                                     prerequisites_of_calc={self.time_ticket()})
        self.DeclareVectorOutputPort("parameters", 2 * n, self._calc_parameters,
                                     prerequisites_of_calc={self.time_ticket()})

    def sample(self, k: int) -> tuple[list[float], list[float], list[float]]:
        """(Ae(k), Be(k), [Ce(k)..., Ke(k)...]) per axis, eq. (1): a pure function of k."""
        Ce, Ke = self.profile(k, self.n_axes)
        pairs = [discrete_matrices(c, s, self.T) for c, s in zip(Ce, Ke)]
        return [p[0] for p in pairs], [p[1] for p in pairs], list(Ce) + list(Ke)

    def matrices(self, k: int) -> tuple[list[float], list[float]]:
        """(Ae(k), Be(k)) per axis, eq. (1)."""
        Ae, Be, _ = self.sample(k)
        return Ae, Be

    def _calc_sample(self, context: Context, value: AbstractValue) -> None:
        value.set_value(self.sample(sample_index(context.get_time(), self.T)))

    def _next(self, context: Context) -> list[float]:
        Ae, Be, _ = self._sample.Eval(context)
        x = context.get_discrete_state_vector().value().tolist()
        fe = self._force.Eval(context).tolist()
        return [Ae[i] * x[i] + Be[i] * fe[i] for i in range(self.n_axes)]

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        # x(k+1) is the (cached) next_position output of the same tick
        discrete_state.set_value(self._next_out.Eval(context))

    def _calc_next_position(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._next(context))

    def _calc_oracle(self, context: Context, output: BasicVector) -> None:
        Ae, Be, _ = self._sample.Eval(context)
        output.SetFromVector(Ae + Be)

    def _calc_parameters(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._sample.Eval(context)[2])
