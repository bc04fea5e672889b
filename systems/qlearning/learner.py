"""The per-axis Q-learning impedance learner :class:`AxisLearner` (lstdq / vi_stat / paper, see
:mod:`systems.qlearning`): all memory in one flat float state vector, which the Drake block
``systems.impedance.QLearningImpedance`` stores as discrete state.
"""
from __future__ import annotations

import math

import numpy as np

from systems import kernels
from systems.kernels import check_backend, python_function
from systems.qlearning.config import LearnerConfig
from systems.qlearning.lqr import augmented_weights, exosystem_matrices, stage_cost
from systems.qlearning.qfunction import PolicyMap, QuadraticBasis, greedy_gain
from systems.validation import require_shape

_GREEDY_M1 = python_function(kernels.greedy_m1)   # L for m = 1 from the six parameters, or refused


def _norm(vector: np.ndarray) -> float:
    """Euclidean norm of a real 1-D array, ``sqrt(v . v)``: what ``np.linalg.norm`` computes for it (same
    dot, same correctly rounded sqrt, so the same bits) without its Python-level dispatch (~2 us)."""
    return math.sqrt(float(vector.dot(vector)))


def _flag(state: np.ndarray, status: float) -> None:
    """Set the status slot, keeping the sticky "closed loop unstable" (3)."""
    if state[1] != 3.0:
        state[1] = status


class AxisLearner:
    """Q-learning impedance adaptation of one axis; all memory in one flat float state vector.

    ``update(state, eta, fe, eta_next)`` processes one transition (eta(k), fe(k) applied, eta(k+1))
    and returns a new vector (the input is not modified). The stage cost is computed from S, R, Ud.

    State layout: [count, status, consecutive refusals, L (1+m), L_greedy (1+m), theta (n)] followed by
    lstdq / vi_stat: [G | F | c] row-major (n x (n + n_psi + 1)); paper: N (n x n), resets.
    status: 0 ok, 1 singular / non-finite solve (kept the previous gain), 2 non-finite state,
    3 closed loop unstable (|x| > max_state; sticky).
    """

    def __init__(self, config: LearnerConfig | None = None, Wd: object = 1.0, Ud: object = 1.0,
                 backend: str | None = None) -> None:
        self.config = config if config is not None else LearnerConfig()
        if self.config.method == "fixed":
            raise ValueError("method 'fixed' learns nothing: its block is systems.impedance.FixedImpedance "
                             "(contact mode: systems.position_learner.FixedPositionPolicy)")
        self.backend = check_backend(backend)       # "numba": :meth:`update` compiled (systems.kernels)
        self.Wd, self.Ud = exosystem_matrices(Wd, Ud)
        self.m = self.Wd.shape[0]
        self.n_eta = 1 + self.m
        self.p = 2 + self.m
        self.basis = QuadraticBasis(self.p)
        self.eta_basis = QuadraticBasis(self.n_eta)
        self.n = self.basis.size
        self.n_psi = self.eta_basis.size
        self._policy_map = PolicyMap(self.basis, self.eta_basis)
        self.Sbar, Rbar = augmented_weights(self.config.S, self.config.R, self.Ud)
        self.R = float(Rbar[0, 0])
        if self.config.initial_gain is None:
            self.initial_gain = np.zeros(self.n_eta)
        else:
            self.initial_gain = require_shape("initial_gain", self.config.initial_gain, (self.n_eta,))
        # layout
        n, q, e = self.n, self.n_psi, self.n_eta
        offset = 3
        self._L = slice(offset, offset + e); offset += e
        self._LG = slice(offset, offset + e); offset += e
        self._THETA = slice(offset, offset + n); offset += n
        if self.config.method == "paper":
            self._N = slice(offset, offset + n * n); offset += n * n
            self._RESETS = offset; offset += 1
        else:
            # statistics as one row-major block [G | F | c] of shape (n, n + n_psi + 1): row i is
            # sum alpha^(k-j) phi_i [phi', psi', r], so one rank-1 update refreshes all three
            self._STATS = slice(offset, offset + n * (n + q + 1)); offset += n * (n + q + 1)
            self._stats_width = n + q + 1
        self._FAST = slice(offset, offset + e); offset += e      # drift filters of the applied gain
        self._SLOW = slice(offset, offset + e); offset += e
        self._ALPHA = offset; offset += 1                          # forgetting factor of the next update
        self._SOFT = offset; offset += 1                           # soft-update factor of the next update
        self._SPREAD = offset; offset += 1                         # running mean square of |L_greedy - L|
        self._TREND = slice(offset, offset + e); offset += e     # drift per sample of the applied gain
        self.state_size = offset
        # the trend follows the optimum's drift, not the start-up transient from L0
        self._trend_start = self.config.warmup_steps + 2.0 * self.config.drift_windows[1]
        self._eye = np.eye(n)
        self._diag = np.arange(n) * (n + 1)
        self._selector = np.zeros(self.p)           # x - Ud sigma = selector . z
        self._selector[0] = 1.0
        self._selector[1:-1] = -self.Ud[0]
        self._ridge_scale = 1.0 / (self.n * self.config.covariance_cap)
        self._rows_list = self.basis.rows.tolist()
        self._cols_list = self.basis.cols.tolist()
        self._kernel = self._kernel_arguments() if self.backend == "numba" else None

    # -- state -----------------------------------------------------------------------------------
    def initial_state(self) -> np.ndarray:
        state = np.zeros(self.state_size)
        state[self._L] = self.initial_gain
        state[self._LG] = self.initial_gain
        if self.config.method == "paper":
            state[self._N] = (self.config.prior * self._eye).reshape(-1)
        else:
            stats = state[self._STATS].reshape(self.n, self._stats_width)
            stats[:, : self.n] = self._eye / self.config.prior
        state[self._FAST] = self.initial_gain
        state[self._SLOW] = self.initial_gain
        fixed = self.config.memory == "fixed"
        state[self._ALPHA] = self.config.alpha if fixed else self.config.alpha_min
        state[self._SOFT] = self.config.soft_update if fixed else self.config.soft_min
        state[self._SPREAD] = -1.0                               # not measured yet
        return state

    def gain(self, state: np.ndarray) -> np.ndarray:
        """Applied gain L (fe = -L eta), shape (1 + m,)."""
        return np.array(state[self._L])

    def memory(self, state: np.ndarray) -> tuple[float, float]:
        """(alpha, soft) that the next update uses (constant unless ``memory="adaptive"``)."""
        return float(state[self._ALPHA]), float(state[self._SOFT])

    def theta(self, state: np.ndarray) -> np.ndarray:
        return np.array(state[self._THETA])

    def q_matrix(self, state: np.ndarray) -> np.ndarray:
        """H of eq. (22) from the current parameter vector, shape (p, p)."""
        return self.basis.to_matrix(state[self._THETA])

    def cost_to_go(self, state: np.ndarray, eta: np.ndarray, fe: float) -> float:
        """``z' H z`` with z = [eta; fe] (Fig. 5)."""
        z = np.empty(self.p)
        z[:-1] = eta
        z[-1] = fe
        return float(self.basis.features(z) @ state[self._THETA])

    def cost_to_go_fast(self, state: list, bases: list, etas: list, forces: list) -> list[float]:
        """:meth:`cost_to_go` for several axes of a flat state list (plain floats, same values)."""
        rows, cols = self._rows_list, self._cols_list
        start = self._THETA.start
        values = []
        for base, eta, fe in zip(bases, etas, forces):
            z = list(eta) + [fe]
            theta = state[base + start:base + start + self.n]
            total = 0.0
            for t, i, j in zip(theta, rows, cols):
                total += z[i] * z[j] * t
            values.append(total)
        return values

    def stage_cost(self, eta: np.ndarray, fe: float) -> float:
        return stage_cost(eta, fe, self.Sbar, self.R)

    def diverged(self, state: np.ndarray) -> str | None:
        """A message when the learner has failed (non-finite memory or |L| > max_gain), else None."""
        total = float(state.sum())              # finite sum => every entry finite (cheap path)
        if not math.isfinite(total) and not np.all(np.isfinite(state)):
            return "learner state is not finite (statistics or covariance overflowed)"
        if state[1] == 3.0:
            return f"closed loop unstable: |x| exceeded max_state = {self.config.max_state:g} m"
        if state[2] >= self.config.max_rejections:
            return (f"H_uu <= 0 (or the minimised Q-function indefinite) for {int(state[2])} consecutive samples "
                    f"(max_rejections = {self.config.max_rejections}): no admissible policy learned")
        gain_norm = math.sqrt(sum(v * v for v in state[self._L].tolist()))
        if gain_norm > self.config.max_gain:
            return f"learned gain |L| = {gain_norm:.3g} exceeds max_gain = {self.config.max_gain:g}"
        if self.config.method == "paper":
            trace = float(state[self._N][self._diag].sum())
            if trace > 1e30:
                return f"covariance trace {trace:.3g} overflowing (eq. 37 with alpha < 1)"
        return None

    # -- update ----------------------------------------------------------------------------------
    def _kernel_arguments(self) -> tuple | None:
        """The constant arguments of :func:`systems.kernels.axis_update` (lstdq, m = 1), else None
        (the numpy code below runs)."""
        config = self.config
        if config.method != "lstdq" or self.m != 1:
            return None
        starts = {"L": self._L.start, "LG": self._LG.start, "THETA": self._THETA.start, "STATS": self._STATS.start,
                  "FAST": self._FAST.start, "SLOW": self._SLOW.start, "ALPHA": self._ALPHA, "SOFT": self._SOFT,
                  "SPREAD": self._SPREAD, "TREND": self._TREND.start, "evaluate_greedy": config.evaluate == "greedy",
                  "adaptive": config.memory == "adaptive"}
        values = {"S": config.S, "R": self.R, "gamma": config.gamma, "max_state": config.max_state,
                  "ridge_scale": self._ridge_scale, "alpha_min": config.alpha_min, "alpha_max": config.alpha_max,
                  "soft_min": config.soft_min, "soft_max": config.soft_max, "fast_window": config.drift_windows[0],
                  "slow_window": config.drift_windows[1], "lag_target": config.lag_target,
                  "warmup_steps": config.warmup_steps, "trend_start": self._trend_start,
                  "trend_gain": config.trend_gain, "step_clip": config.step_clip,
                  "spread_window": config.spread_window}
        layout = np.array([int(starts[name]) for name in kernels.AXIS_LAYOUT], dtype=np.int64)
        settings = np.array([float(values[name]) for name in kernels.AXIS_SETTINGS])
        index = [np.ascontiguousarray(i, dtype=np.int64) for i in (self.basis.rows, self.basis.cols,
                                                                   self.eta_basis.rows, self.eta_basis.cols)]
        for array in (layout, settings, *index):
            array.setflags(write=False)
        return (layout, settings, *index, np.ascontiguousarray(self._selector))

    def update(self, state: np.ndarray, eta: np.ndarray, fe: float, eta_next: np.ndarray) -> np.ndarray:
        if self._kernel is not None:             # the same update, compiled (systems.kernels.axis_update)
            return kernels.axis_update(np.asarray(state, dtype=float), np.asarray(eta, dtype=float), float(fe),
                                       np.asarray(eta_next, dtype=float), *self._kernel)
        new = np.array(state, dtype=float)       # copy: update is a pure function of its inputs
        fe = float(fe)
        z = np.empty(self.p)                     # per call: the learner is shared by every context
        z[:-1] = eta
        z[-1] = fe
        phi = z[self.basis.rows] * z[self.basis.cols]
        error = float(self._selector @ z)        # x - Ud sigma
        r = self.config.S * error * error + self.R * fe * fe          # eq. (17)
        eta_next = np.asarray(eta_next, dtype=float)
        if not abs(float(eta_next[0])) <= self.config.max_state:
            new[1] = 3.0                          # the learned loop has left any sane region
        # a sample whose force is exactly the policy's (no exploration) says nothing
        # about H_uu: a refusal then holds the gain but does not count towards max_rejections
        policy_force = -float(state[self._L] @ z[:-1])
        excited = abs(fe - policy_force) > 1e-9 * (abs(fe) + abs(policy_force))
        refusals = new[2]
        if self.config.method == "paper":
            self._update_paper(new, phi, r, eta_next)
        else:
            self._update_statistics(new, phi, r, eta_next)
            if self.config.memory == "adaptive":
                new[self._ALPHA], new[self._SOFT] = self._adapt_memory(new)
        if not excited and new[2] > refusals:
            new[2] = refusals
        new[0] += 1.0
        return new

    def _adapt_memory(self, new: np.ndarray) -> tuple[float, float]:
        """(alpha, soft) of the next update from the measured drift of the applied gain.

        A low-pass ``F <- F + (L - F) / w`` lags a gain drifting at v per sample by ``w v``, so the
        fast and slow filters (``drift_windows`` = (w_f, w_s)) give the relative drift per sample
        ``rho = |F_f - F_s| / ((w_s - w_f) |L|)``, insensitive to isolated outliers of L. A memory of
        ``W = lag_target / rho`` samples keeps the lag error near ``lag_target``:
        ``factor = 1 - 1/W``, clipped to [alpha_min, alpha_max] and [soft_min, soft_max].
        """
        config = self.config
        L = new[self._L]
        fast_window, slow_window = config.drift_windows
        fast, slow = new[self._FAST], new[self._SLOW]
        fast += (L - fast) / fast_window
        slow += (L - slow) / slow_window
        lag = fast - slow
        norm = _norm(L)
        drift = _norm(lag) / (slow_window - fast_window)
        if not (norm > 0.0 and math.isfinite(drift)):
            return config.alpha_min, config.soft_min
        factor = 1.0 - drift / (config.lag_target * norm) if drift > 0.0 else 1.0
        return (min(max(factor, config.alpha_min), config.alpha_max),
                min(max(factor, config.soft_min), config.soft_max))

    def _greedy(self, theta: np.ndarray) -> np.ndarray | None:
        """Policy improvement eq. (27), ``L = H_uu^-1 H_u,eta``, or None when the estimate is unusable
        (:func:`systems.qlearning.qfunction.greedy_gain`, relative tolerance 1e-12; for m = 1 the same
        test written out on the six parameters, the hot path of the Drake block).

        Accepted only if H_uu > 0, everything is finite and the minimised Q-function
        ``eta' (H_ee - H_eu H_uu^-1 H_ue) eta`` (a cost-to-go, so >= 0) is positive semidefinite.
        """
        if self.n_eta == 2:       # the compiled kernel's own statements, run by Python (one home)
            gain = np.empty(2)
            return gain if _GREEDY_M1(np.asarray(theta, dtype=float), gain) else None
        return greedy_gain(self.basis.to_matrix(theta), 1e-12)

    def _update_statistics(self, new: np.ndarray, phi: np.ndarray, r: float, eta_next: np.ndarray) -> None:
        config = self.config
        alpha = new[self._ALPHA]
        n = self.n
        stats = new[self._STATS].reshape(n, self._stats_width)
        row = np.empty(self._stats_width)         # per call (no scratch on self)
        row[:n] = phi
        row[n:-1] = eta_next[self.eta_basis.rows] * eta_next[self.eta_basis.cols]     # psi(eta_next)
        row[-1] = r
        stats *= alpha
        stats += phi[:, None] * row
        G = stats[:, :n]                          # G = sum alpha^(k-i) phi phi'
        F = stats[:, n:-1]                        # F = sum alpha^(k-i) phi psi(eta_next)'
        c = stats[:, -1]                          # c = sum alpha^(k-i) phi r
        # C(L): basis of z_next = [eta_next; -L eta_next] from psi(eta_next), for the evaluated policy
        C = self._policy_map.matrix(new[self._LG] if config.evaluate == "greedy" else new[self._L])
        if config.method == "lstdq":              # (G - gamma F C') theta = c
            system = F @ C.T
            system *= -config.gamma
            system += G
            rhs = c
        else:                                     # vi_stat: G theta_new = c + gamma F C' theta_old
            system = G.copy()
            rhs = c + config.gamma * (F @ (C.T @ new[self._THETA]))
        diagonal = system.reshape(-1)[:: n + 1]   # view
        diagonal += system.trace() * self._ridge_scale                    # covariance cap (ridge)
        try:
            theta = np.linalg.solve(system, rhs)
        except np.linalg.LinAlgError:
            _flag(new, 1.0)
            return
        if not math.isfinite(float(theta.sum())):
            _flag(new, 1.0)
            return
        _flag(new, 0.0)
        new[self._THETA] = theta
        greedy = self._greedy(theta)
        if greedy is None:
            new[2] += 1.0
            return
        new[self._LG] = greedy
        new[2] = 0.0                              # consecutive refusals
        if new[0] + 1.0 >= config.warmup_steps:   # low-pass policy update
            L, trend = new[self._L], new[self._TREND]
            step = (1.0 - new[self._SOFT]) * self._robust_step(new, greedy - L - trend)
            L += trend + step                     # Holt's linear filter: level and trend
            if new[0] >= self._trend_start:       # after the start-up transient
                trend += config.trend_gain * step

    def _robust_step(self, new: np.ndarray, step: np.ndarray) -> np.ndarray:
        """The policy step ``L_greedy - L``, its norm clipped to ``step_clip`` times its running RMS."""
        config = self.config
        if not math.isfinite(config.step_clip):
            return step
        size = _norm(step)
        spread = new[self._SPREAD]
        if spread < 0.0:
            new[self._SPREAD] = size * size
            return step
        bound = config.step_clip * math.sqrt(spread)
        clipped = min(size, bound)
        new[self._SPREAD] = spread + (clipped * clipped - spread) / config.spread_window
        return step if size <= bound else step * (bound / size)

    def _update_paper(self, new: np.ndarray, phi: np.ndarray, r: float, eta_next: np.ndarray) -> None:
        """Eqs. (30)-(38): EWRLS on rho = r + gamma theta' phi([eta_next; -L eta_next])."""
        config = self.config
        n = self.n
        theta = new[self._THETA]
        N = new[self._N].reshape(n, n)
        z_next = np.empty(self.p)
        z_next[:-1] = eta_next
        z_next[-1] = -float(new[self._LG] @ eta_next)
        rho = r + config.gamma * float(self.basis.features(z_next) @ theta)      # target of eq. 34
        Nphi = N @ phi
        gain = Nphi / (config.alpha + float(phi @ Nphi))                           # eq. 36 (scalar alpha)
        theta += gain * (rho - float(theta @ phi))                                 # eq. 35
        N -= np.outer(gain, Nphi)                                                  # eq. 37
        N *= 1.0 / config.alpha
        if not np.all(np.isfinite(new)):
            _flag(new, 2.0)
            return
        # eq. 38: reset when N is close to singular; plus an optional trace cap
        if (np.linalg.eigvalsh(0.5 * (N + N.T))[0] <= config.paper_reset_threshold
                or N.reshape(-1)[self._diag].sum() > config.paper_trace_cap):
            N[...] = config.prior * self._eye
            new[self._RESETS] += 1.0
        # eq. 27 directly (no low-pass): the greedy gain is applied
        H = self.basis.to_matrix(theta)
        h_uu = H[-1, -1]
        if h_uu > 0.0 and np.all(np.isfinite(H)):
            greedy = H[-1, :-1] / h_uu
            new[self._LG] = greedy
            new[2] = 0.0
            if new[0] + 1 >= config.warmup_steps:
                new[self._L] = greedy
        else:
            new[2] += 1.0


__all__ = ["AxisLearner"]
