"""The contact-mode learner :class:`ContactAxisLearner`: position-policy LSTD-Q of one axis on relabelled
transitions, its cost rebuilt from the force fit (:mod:`systems.contact_learning`); all memory in one flat
float vector, which the Drake block ``systems.position_learner.PositionLearner`` stores as discrete state.
"""
from __future__ import annotations

import math

import numpy as np

from systems import kernels
from systems.contact_learning.config import ContactConfig
from systems.contact_learning.force_fit import ForceFit
from systems.qlearning.lqr import exosystem_matrices
from systems.qlearning.qfunction import PolicyMap, QuadraticBasis, greedy_gain
from systems.kernels import check_backend
from systems.validation import require_in_interval, require_nonnegative, require_positive


class ContactAxisLearner:
    """Position-policy LSTD-Q of one axis; all memory in one flat float vector.

    ``update(state, eta, a, fm, eta_next)`` processes the relabelled transition (eta(k), a(k) =
    x(k+1) realized, fm(k) averaged measured force, eta(k+1)) and returns a new vector.

    Layout: [count, status, refusals, K (1+m), theta (n), stats (n x (n + n_psi + 5)), force fit].
    stats row i = sum alpha^(k-j) phi_i [phi', psi(eta_next)', S e^2, R fm^2, x^2, x u, u^2] (e = x -
    Ud sigma, u = a - x), so that the cost column can be rebuilt from the latest force fit:
    ``c = c_S + R [w_x^2, 2 w_x w_u, w_u^2] . c_v`` ("fitted") or ``c_S + c_fm`` ("measured").
    status: 0 ok, 1 singular solve, 3 |x| > max_state (sticky).
    """

    def __init__(self, config: ContactConfig | None = None, gamma: float = 0.99, S: float = 1.0, R: float = 0.2,
                 Wd=1.0, Ud=1.0, backend: str | None = None):
        self.config = config if config is not None else ContactConfig()
        self.backend = check_backend(backend)       # "numba": :meth:`update` compiled (systems.kernels)
        self.gamma = require_in_interval("learner.gamma", gamma, 0.0, 1.0)
        self.S = float(require_nonnegative("learner.S", S))
        self.R = float(require_positive("learner.R", R))
        self.Wd, self.Ud = exosystem_matrices(Wd, Ud)
        self.m = m = self.Wd.shape[0]
        self.n_eta = 1 + m
        if len(self.config.initial_gain) != self.n_eta:
            raise ValueError(f"contact.initial_gain must have 1 + m = {self.n_eta} entries, "
                             f"got {len(self.config.initial_gain)}")
        self.basis = QuadraticBasis(2 + m)
        self.eta_basis = QuadraticBasis(self.n_eta)
        self.n, self.n_psi = self.basis.size, self.eta_basis.size
        self._policy_map = PolicyMap(self.basis, self.eta_basis)
        self.fit = ForceFit(self.config.fit_memory_min, self.config.fit_memory_max,
                            self.config.fit_target_rel_std, self.config.fit_trend_scale,
                            offset=self.config.fit_offset)
        # internal units (docs/contact.md "Physical scale"): positions in x_scale = max_step_m, forces in
        # f_scale = x_scale sqrt(S/R) (the force whose cost R f^2 equals S x_scale^2), cost in S x_scale^2;
        # every statistic, prior, ridge and guard then sees numbers of order 1 at 1 mN as at 10 N
        self.x_scale = float(self.config.max_step_m)
        self.f_scale = self.x_scale * math.sqrt(self.S / self.R) if self.S > 0 else 1.0
        cost_unit = self.S * self.x_scale ** 2 if self.S > 0 else self.R
        self._S_n = self.S * self.x_scale ** 2 / cost_unit
        self._R_n = self.R * self.f_scale ** 2 / cost_unit
        n, e = self.n, self.n_eta
        self._width = n + self.n_psi + 5
        self._K = slice(3, 3 + e)
        self._THETA = slice(self._K.stop, self._K.stop + n)
        self._STATS = slice(self._THETA.stop, self._THETA.stop + n * self._width)
        self._FIT = slice(self._STATS.stop, self._STATS.stop + self.fit.size)
        self.state_size = self._FIT.stop
        self._selector = np.concatenate([[1.0], -self.Ud[0]])
        self._kernel = self._kernel_arguments() if self.backend == "numba" else None

    def _kernel_arguments(self) -> tuple | None:
        """The constant arguments of :func:`systems.kernels.contact_update` (m = 1), else None (the
        numpy code of :meth:`update` runs)."""
        if self.m != 1:
            return None
        config, fit = self.config, self.fit
        starts = {"K": self._K.start, "THETA": self._THETA.start, "STATS": self._STATS.start, "FIT": self._FIT.start,
                  "fitted": config.force_model == "fitted", "offset": fit.offset}
        values = {"max_state": config.max_state, "x_scale": self.x_scale, "f_scale": self.f_scale, "S_n": self._S_n,
                  "R_n": self._R_n, "alpha": config.alpha, "gamma": self.gamma, "ridge": config.ridge,
                  "warmup_steps": config.warmup_steps, "max_gain_K1": config.max_gain_K1,
                  "memory_min": fit.memory_min, "memory_max": fit.memory_max, "target": fit.target}
        arrays = [np.array([int(starts[name]) for name in kernels.CONTACT_LAYOUT], dtype=np.int64),
                  np.array([float(values[name]) for name in kernels.CONTACT_SETTINGS])]
        arrays += [np.ascontiguousarray(i, dtype=np.int64) for i in (self.basis.rows, self.basis.cols,
                                                                     self.eta_basis.rows, self.eta_basis.cols)]
        arrays += [np.ascontiguousarray(self._selector, dtype=float), fit.shift_matrix(),
                   np.ascontiguousarray(fit.current, dtype=np.int64)]
        for array in arrays:
            array.setflags(write=False)
        return tuple(arrays)

    def initial_state(self) -> np.ndarray:
        state = np.zeros(self.state_size)
        state[self._K] = self.config.initial_gain
        stats = state[self._STATS].reshape(self.n, self._width)
        stats[:, : self.n] = np.eye(self.n) / self.config.prior
        state[self._FIT] = self.fit.initial_state()
        return state

    def gain(self, state: np.ndarray) -> np.ndarray:
        """Policy gain K (1 + m,): a = K eta."""
        return np.array(state[self._K])

    def force_coefficients(self, state: np.ndarray) -> np.ndarray:
        """Fitted (w_x, w_u) [N/m] of fm ~ w_x x + w_u u (+ offset)."""
        return self.fit.coefficients(state[self._FIT]) * (self.f_scale / self.x_scale)

    def force_offset(self, state: np.ndarray) -> float:
        """Fitted force offset [N] (0 unless ``contact.fit_offset``)."""
        return self.fit.force_offset(state[self._FIT]) * self.f_scale

    def fit_memory(self, state: np.ndarray) -> float:
        return float(state[self._FIT][0])

    def q_matrix(self, state: np.ndarray) -> np.ndarray:
        return self.basis.to_matrix(state[self._THETA])

    def diverged(self, state: np.ndarray) -> str | None:
        """A message when the learner has failed, else None."""
        if not np.all(np.isfinite(state)):
            return "learner state is not finite (statistics overflowed)"
        if state[1] == 3.0:
            return f"closed loop unstable: |x| exceeded contact.max_state = {self.config.max_state:g} m"
        if state[2] >= self.config.max_rejections:
            return (f"no admissible greedy policy (H_aa <= 0 or |K1| >= contact.max_gain_K1) for {int(state[2])} "
                    f"consecutive samples (contact.max_rejections = {self.config.max_rejections})")
        return None

    def greedy(self, theta: np.ndarray) -> np.ndarray | None:
        """``K = -H_aa^-1 H_a,eta`` when H_aa > 0, the minimised Q is positive semidefinite (relative
        tolerance 1e-9, :func:`systems.qlearning.qfunction.greedy_gain`; a = K eta is its u = -L eta) and
        |K1| < max_gain_K1; else None."""
        L = greedy_gain(self.basis.to_matrix(theta), 1e-9)
        if L is None:
            return None
        K = -L
        if not abs(K[0]) < self.config.max_gain_K1:
            return None
        return K

    def update(self, state: np.ndarray, eta, a: float, fm: float, eta_next) -> np.ndarray:
        """One relabelled transition (eta [m] (1+m,), a [m], fm [N], eta_next [m]) -> new state."""
        if self._kernel is not None:             # the same update, compiled (systems.kernels.contact_update)
            return kernels.contact_update(np.asarray(state, dtype=float), np.asarray(eta, dtype=float), float(a),
                                          float(fm), np.asarray(eta_next, dtype=float), *self._kernel)
        config = self.config
        new = np.array(state, dtype=float)
        if not abs(float(np.asarray(eta_next, dtype=float)[0])) <= config.max_state:
            new[1] = 3.0
        eta = np.asarray(eta, dtype=float) / self.x_scale           # internal units (see __init__)
        eta_next = np.asarray(eta_next, dtype=float) / self.x_scale
        x, a, fm = float(eta[0]), float(a) / self.x_scale, float(fm) / self.f_scale
        u = a - x
        new[self._FIT] = self.fit.update(new[self._FIT], x, u, fm)
        fm_true = fm - self.fit.force_offset(new[self._FIT])         # the offset is no force of the medium
        z = np.concatenate([eta, [a]])
        phi = self.basis.features(z)
        error = float(self._selector @ eta)
        row = np.concatenate([phi, self.eta_basis.features(eta_next),
                              [self._S_n * error * error, self._R_n * fm_true * fm_true, x * x, x * u, u * u]])
        n = self.n
        stats = new[self._STATS].reshape(n, self._width)
        stats *= config.alpha
        stats += phi[:, None] * row
        G, F = stats[:, :n], stats[:, n:n + self.n_psi]
        c = stats[:, n + self.n_psi].copy()
        if config.force_model == "fitted":
            wx, wu = self.fit.coefficients(new[self._FIT])
            c += self._R_n * (stats[:, -3:] @ np.array([wx * wx, 2.0 * wx * wu, wu * wu]))
        else:
            c += stats[:, n + self.n_psi + 1]
        C = self._policy_map.matrix(-new[self._K])           # z_next = [eta'; K eta'] = [I; -L] eta'
        system = G - self.gamma * F @ C.T
        system[np.diag_indices(n)] += np.trace(system) * config.ridge
        new[0] += 1.0
        try:
            theta = np.linalg.solve(system, c)
        except np.linalg.LinAlgError:
            new[1] = new[1] if new[1] == 3.0 else 1.0
            return new
        if not np.all(np.isfinite(theta)):
            new[1] = new[1] if new[1] == 3.0 else 1.0
            return new
        new[1] = new[1] if new[1] == 3.0 else 0.0
        new[self._THETA] = theta
        if new[0] < config.warmup_steps:
            return new
        K = self.greedy(theta)
        if K is None:
            new[2] += 1.0
            return new
        new[2] = 0.0
        new[self._K] = K
        return new


__all__ = ["ContactAxisLearner"]
