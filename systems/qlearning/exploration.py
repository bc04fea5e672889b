"""Exploration of the per-axis learner (docs/theory.md §4): the deterministic sequence w(k)
(:class:`ExplorationSequence`), the unit-scale signal u(k) shared by the learned loop and its twin
(:class:`ExplorationSignal`), and the amplitude a(k) fitted on each loop's own measurements
(:class:`ExplorationScheduler`); the exploration force is ``a(k) u(k)``.
"""
from __future__ import annotations

import functools
import math

import numpy as np

from systems.qlearning.config import ExplorationConfig
from systems.validation import require_int


@functools.lru_cache(maxsize=32)
def _uniform_block(seed: int, n_axes: int, chunk: int, index: int) -> np.ndarray:
    """Chunk ``index`` of the exploration sequence: ``default_rng([seed, index])`` uniform in [-1, 1],
    shape (chunk, n_axes), read-only. A bounded memo of a pure function of its arguments (shared by every
    block and context with the same seed; functools.lru_cache is thread-safe)."""
    block = np.random.default_rng([seed, index]).uniform(-1.0, 1.0, size=(chunk, n_axes))
    block.setflags(write=False)
    return block


class ExplorationSequence:
    """Deterministic w(k) uniform in [-1, 1] per axis, a function of (seed, k) only.

    Generated lazily in chunks of ``chunk`` samples, chunk c from ``default_rng([seed, c])``
    (:func:`_uniform_block`, memoised on its arguments), so any access order gives the same values.
    """

    def __init__(self, seed: int, n_axes: int, chunk: int = 4096) -> None:
        self.seed = require_int("seed", seed, 0)
        self.n_axes = require_int("n_axes", n_axes, 1)
        self.chunk = require_int("chunk", chunk, 1)

    def _block(self, index: int) -> np.ndarray:
        return _uniform_block(self.seed, self.n_axes, self.chunk, index)

    def value(self, k: int) -> np.ndarray:
        k = int(k)
        if k < 0:
            raise ValueError(f"k must be >= 0, got {k}")
        index, offset = divmod(k, self.chunk)
        return self._block(index)[offset].copy()

    def value_list(self, k: int) -> list[float]:
        """``value(k)`` as a list of floats (hot path of the impedance blocks)."""
        k = int(k)
        if k < 0:
            raise ValueError(f"k must be >= 0, got {k}")
        index, offset = divmod(k, self.chunk)
        return _uniform_block(self.seed, self.n_axes, self.chunk, index)[offset].tolist()

    def values(self, k0: int, count: int) -> np.ndarray:
        """Rows w(k0) .. w(k0 + count - 1), shape (count, n_axes)."""
        return np.array([self.value(k) for k in range(int(k0), int(k0) + int(count))]).reshape(-1, self.n_axes)


class ExplorationSignal:
    """Unit-scale exploration u(k) per axis (the force is ``a(k) u(k)``, a from the scheduler).

    scheduled: u = w (uniform in [-1, 1]); white: u = sqrt(3) w (unit RMS); sines: unit-RMS sum of
    sines, log-spaced frequencies, phases from the seed; none: 0.
    """

    def __init__(self, config: ExplorationConfig, n_axes: int) -> None:
        self.config = config
        self.n_axes = require_int("n_axes", n_axes, 1)
        self.sequence = ExplorationSequence(config.seed, n_axes)
        n = config.n_sines
        self._omega = 2.0 * math.pi * np.geomspace(config.f_min_hz, config.f_max_hz, n) * config.sample_period
        rng = np.random.default_rng([config.seed, 0x5E5])
        self._phase = rng.uniform(0.0, 2.0 * math.pi, size=(n_axes, n))
        self._scale = math.sqrt(2.0 / n)

    def unit(self, k: int) -> np.ndarray:
        kind = self.config.kind
        if kind == "scheduled":
            return self.sequence.value(k)
        if kind == "white":
            return math.sqrt(3.0) * self.sequence.value(k)
        if kind == "sines":
            return self._scale * np.sin(self._omega[None, :] * int(k) + self._phase).sum(axis=1)
        return np.zeros(self.n_axes)

    def unit_list(self, k: int) -> list[float]:
        """``unit(k)`` as a list of floats (same values)."""
        if self.config.kind == "scheduled":
            return self.sequence.value_list(k)
        return self.unit(k).tolist()


class ExplorationScheduler:
    """Amplitude a(k) of the exploration for one axis, from the loop's own measurements (docs/theory.md §4).

    scheduled: ``a = J / |Be_hat|`` clipped to [min_amplitude, max_amplitude], Be_hat from a
    forgetting RLS fit of x(k+1) on [x(k), fe(k), 1] (Be_hat shapes only the exploration, never the
    policy); white / sines: ``a = std``; none: 0. State vector: [count, beta (3), P (3x3)].
    """

    _COUNT = 0
    _BETA = slice(1, 4)
    _P = slice(4, 13)

    def __init__(self, config: ExplorationConfig | None = None) -> None:
        self.config = config if config is not None else ExplorationConfig()
        self.state_size = 13

    def initial_state(self) -> np.ndarray:
        state = np.zeros(self.state_size)
        state[self._P] = (self.config.rls_prior * np.eye(3)).reshape(-1)
        return state

    def be_estimate(self, state: np.ndarray) -> float:
        return float(state[2])

    def amplitude(self, state: np.ndarray) -> float:
        config = self.config
        if config.kind in ("white", "sines"):
            return config.std
        if config.kind == "none":
            return 0.0
        if state[self._COUNT] < config.rls_warmup_steps:
            return config.min_amplitude
        be = abs(state[2])
        if not be > 0.0:          # also catches NaN
            return config.max_amplitude
        return min(max(config.target_step_m / be, config.min_amplitude), config.max_amplitude)

    def update(self, state: np.ndarray, x: float, fe: float, x_next: float) -> np.ndarray:
        """One RLS step with forgetting on ``x_next = [x, fe, 1] . beta``; returns a new state."""
        return np.array(self.step(state.tolist(), x, fe, x_next))

    def step(self, values: list[float], x: float, fe: float, x_next: float) -> list[float]:
        """:meth:`update` on the state as a list of floats (the same numbers; the numpy twins of
        ``systems.sampled_cascade`` keep it as a list)."""
        if self.config.kind != "scheduled":
            return [values[0] + 1.0] + values[1:]
        lam = self.config.rls_forgetting
        count, b0, b1, b2, p00, p01, p02, p10, p11, p12, p20, p21, p22 = values
        r0, r1 = float(x), float(fe)                     # regressor [x, fe, 1]
        q0 = p00 * r0 + p01 * r1 + p02                   # P r
        q1 = p10 * r0 + p11 * r1 + p12
        q2 = p20 * r0 + p21 * r1 + p22
        denominator = lam + r0 * q0 + r1 * q1 + q2
        g0, g1, g2 = q0 / denominator, q1 / denominator, q2 / denominator
        residual = float(x_next) - (r0 * b0 + r1 * b1 + b2)
        scale = 1.0 / lam
        # P <- (P - g (P r)') / lam, symmetrised
        p00 = (p00 - g0 * q0) * scale
        p11 = (p11 - g1 * q1) * scale
        p22 = (p22 - g2 * q2) * scale
        p01 = 0.5 * ((p01 - g0 * q1) + (p10 - g1 * q0)) * scale
        p02 = 0.5 * ((p02 - g0 * q2) + (p20 - g2 * q0)) * scale
        p12 = 0.5 * ((p12 - g1 * q2) + (p21 - g2 * q1)) * scale
        beta = [b0 + g0 * residual, b1 + g1 * residual, b2 + g2 * residual]
        trace = p00 + p11 + p22
        prior = self.config.rls_prior
        if not (math.isfinite(trace) and trace < 1e3 * prior and math.isfinite(beta[1])):
            if not all(math.isfinite(b) for b in beta):      # restart the fit
                beta = [0.0, 0.0, 0.0]
            return [count + 1.0] + beta + [prior, 0.0, 0.0, 0.0, prior, 0.0, 0.0, 0.0, prior]
        return [count + 1.0] + beta + [p00, p01, p02, p01, p11, p12, p02, p12, p22]

__all__ = ["ExplorationScheduler", "ExplorationSequence", "ExplorationSignal"]
