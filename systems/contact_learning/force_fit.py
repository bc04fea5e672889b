"""The contact learner's force fit (:class:`ForceFit`): exponentially weighted least squares of the measured
force on the motion, with a quadratic time trend and an adaptive memory (docs/contact.md).
"""
from __future__ import annotations

import math

import numpy as np


class ForceFit:
    """Exponentially weighted least squares ``fm(i) ~ w(tau_i)' v(i)``, ``v = [x, u]`` (or
    ``[x, u, 1]`` with ``offset``: an unknown force offset ``w_0``), with
    ``w(tau) = w0 + w1 tau + w2 tau^2`` and ``tau = (i - k) / trend_scale`` (so ``w_hat = w0``, the
    fit at the current sample: no lag). The memory L (forgetting ``1 - 1/L``) adapts so that the
    predicted relative std of ``w_hat_u`` stays ``target``:
    ``L <- clip(L exp(0.01 clip(ln(rho / target), +-1)), L_min, L_max)``.

    Flat state: [L, s2 (residual variance), count, M (3p x 3p), b (3p)] with p = 2 (3 with the
    offset), regressor ``r = v kron [1, tau, tau^2]``; a new sample shifts tau by -1/trend_scale, a
    linear map of the statistics.
    """

    def __init__(self, memory_min: float = 20.0, memory_max: float = 500.0, target: float = 0.02,
                 trend_scale: float = 100.0, prior: float = 1e12, offset: bool = False):
        self.memory_min, self.memory_max = float(memory_min), float(memory_max)
        self.target, self.prior = float(target), float(prior)
        self.offset = bool(offset)
        self.p = p = 3 if self.offset else 2
        self.d = d = 3 * p
        self.size = 3 + d * d + d
        delta = 1.0 / float(trend_scale)
        shift = np.array([[1.0, 0.0, 0.0], [-delta, 1.0, 0.0], [delta * delta, -2.0 * delta, 1.0]])
        self._shift = np.kron(np.eye(p), shift)
        self._M = slice(3, 3 + d * d)
        self._b = slice(3 + d * d, self.size)
        self._current = np.arange(p) * 3          # entries of w0 (the fit at tau = 0) in theta

    @property
    def current(self) -> np.ndarray:
        """Indices (p,) of w0 (the fit at the current sample) in theta."""
        return self._current.copy()

    def shift_matrix(self) -> np.ndarray:
        """The map (3p x 3p) of the statistics when a new sample shifts tau by -1/trend_scale (a copy)."""
        return self._shift.copy()

    def initial_state(self) -> np.ndarray:
        state = np.zeros(self.size)
        state[0] = self.memory_min
        state[self._M] = (np.eye(self.d) / self.prior).reshape(-1)
        return state

    def _theta(self, state: np.ndarray) -> np.ndarray | None:
        M = state[self._M].reshape(self.d, self.d)
        try:
            return np.linalg.solve(M + np.trace(M) * 1e-12 * np.eye(self.d), state[self._b])
        except np.linalg.LinAlgError:
            return None

    def coefficients(self, state: np.ndarray) -> np.ndarray:
        """w_hat = (w_x, w_u) [N/m] at the current sample (zeros before any data)."""
        theta = self._theta(state)
        return np.zeros(2) if theta is None else theta[self._current[:2]]

    def force_offset(self, state: np.ndarray) -> float:
        """The fitted offset w_0 [N] at the current sample (0 without ``offset``)."""
        theta = self._theta(state) if self.offset else None
        return 0.0 if theta is None else float(theta[self._current[2]])

    def _predict(self, state: np.ndarray, v: np.ndarray) -> float:
        theta = self._theta(state)
        return 0.0 if theta is None else float(theta[self._current] @ v)

    def update(self, state: np.ndarray, x: float, u: float, fm: float) -> np.ndarray:
        new = np.array(state, dtype=float)
        memory = new[0]
        lam = 1.0 - 1.0 / memory
        d = self.d
        M = new[self._M].reshape(d, d)
        b = new[self._b]
        v = np.array([x, u, 1.0][:self.p])
        r = np.zeros(d)
        r[self._current] = v
        residual = float(fm) - self._predict(new, v)                      # a-priori residual
        M[...] = lam * (self._shift @ M @ self._shift.T) + np.outer(r, r)
        b[...] = lam * (self._shift @ b) + r * float(fm)
        new[self._M] = M.reshape(-1)
        new[self._b] = b
        new[2] += 1.0
        new[1] = residual * residual if new[2] <= 1 else lam * new[1] + (1.0 - lam) * residual * residual
        w = self.coefficients(new)
        try:
            unit = np.eye(d)[self._current[1]]
            var_u = new[1] * float(np.linalg.solve(M + np.trace(M) * 1e-12 * np.eye(d), unit)[self._current[1]])
        except np.linalg.LinAlgError:
            var_u = math.inf
        if new[2] > d and abs(w[1]) > 0 and math.isfinite(var_u):
            rho = math.sqrt(max(var_u, 0.0)) / abs(w[1])
            step = 0.01 * min(max(math.log(max(rho, 1e-300) / self.target), -1.0), 1.0)
            new[0] = min(max(memory * math.exp(step), self.memory_min), self.memory_max)
        return new


__all__ = ["ForceFit"]
