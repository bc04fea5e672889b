"""Contact mode: position-policy Q-learning from measured force and motion (docs/theory.md §10).

Plain numpy; the Drake block is :class:`systems.position_learner.PositionLearner`.

In contact mode the arm touches a Kelvin-Voigt environment (``systems/contact_environment.py``) and
the learner cannot command a force: it commands the tip's next position. Per Cartesian axis:

- state ``eta(k) = [x(k); sigma(k)]`` (x: measured tip penetration ``p_tip - p_rest`` at kT [m]);
- action ``a(k)`` = the tip position *reached* at k+1 (relabelling: ``a(k) := x(k+1)`` measured,
  not the commanded reference: the arm is not a one-step tracker and the commanded action makes
  [x, sigma] non-Markov, docs/theory.md §10). LSTD-Q is off-policy, so relabelling is allowed;
- stage cost ``r = S (x - Ud sigma)^2 + R fe^2`` (eq. 9) with fe the force averaged over the
  sample [kT, (k+1)T] (``systems.sensors.AveragingForceSensor``);
- greedy policy ``a = K eta = K1 x + K2 sigma`` from ``Q(eta, a) = z' H z``, z = [eta; a].

Fitted-force LSTD-Q (the default, ``ContactConfig.force_model = "fitted"``): the measured force
is noisy (a 2 mN sensor noise is 10 % of the contact force) and enters only the cost; with ~20
samples of memory its variance made the plain learner diverge. Per axis the measured force is
fitted as ``fm ~ w' v``, ``v = [x, u]`` (u = realized increment a - x) by exponentially weighted
least squares with a quadratic time trend (:class:`ForceFit`); the cost's force part of every
sample in the LSTD-Q window is rebuilt from the latest fit. Honest reading: the robustness comes
from the two-parameter force fit; LSTD-Q then solves the Riccati equation of the fitted force law
(docs/contact.md). ``force_model = "measured"`` is the plain learner (cost from the measured force).

The oracle (:func:`contact_oracle_gain`) is the frozen-time discounted LQR of the sampled contact,
with a cross term (docs/theory.md §10).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from systems.qlearning import QuadraticBasis, _PolicyMap, discounted_lqr_gain, exosystem_matrices
from systems.validation import (require_choice, require_finite, require_in_interval, require_int, require_nonnegative,
                                require_positive)

FORCE_MODELS = ("fitted", "measured")
FORCE_SOURCES = ("sensor", "joint_torque")
AXIS_NAMES = ("x", "y", "z")


def check_axes(axes) -> tuple[str, ...]:
    """``contact.axes`` as a tuple of distinct names from x, y, z in world order (ValueError naming the field)."""
    if isinstance(axes, str):
        axes = (axes,)
    values = tuple(axes)
    if not values or any(a not in AXIS_NAMES for a in values) or len(set(values)) != len(values):
        raise ValueError(f"contact.axes must be distinct names among {list(AXIS_NAMES)}, got {list(values)}")
    return tuple(a for a in AXIS_NAMES if a in values)



# ----------------------------------------------------------------------------------------------
# Configuration
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ContactConfig:
    """Contact-mode settings (``contact.*`` in a scenario file). Units SI; defaults from the studies
    in docs/contact.md. The cost (gamma, S, R) is the scenario's ``learner`` section.

    Learner: ``alpha`` forgetting of the LSTD-Q statistics in (0, 1]; ``warmup_steps`` samples at
    the initial policy ``initial_gain`` = (K1, K2) (default 0: "go to rest", stable);
    ``prior`` c0 (statistics start at I / c0); ``ridge`` relative ridge of the solve;
    ``max_gain_K1`` greedy gains with |K1| >= this are refused (the x loop must contract);
    ``max_rejections`` consecutive refusals (H_aa <= 0 or guard) that stop the run
    (``LearnerDivergedError``); ``max_state`` [m] |x| beyond which the loop is unstable.
    ``force_model``: "fitted" (default) or "measured" (see the module docstring).
    Force fit: memory ``fit_memory_min`` .. ``fit_memory_max`` samples, adapted so that the predicted
    relative std of the fitted motion coefficient stays ``fit_target_rel_std``; ``fit_trend_scale``
    [samples] scales the time trend's tau.
    Exploration: ``exploration_n_sines`` sines log-spaced in [``exploration_f_min_hz``,
    ``exploration_f_max_hz``] (below Nyquist 1/(2T)), RMS ``exploration_rms_m`` [m] times a gain in
    [``exploration_gain_min``, ``exploration_gain_max``] adapted so that the force signal
    |w_u| rms(u) stays ``exploration_force_target_N``; ``exploration_seed`` (phases).
    Reference limits: |xr(k+1) - xr(k)| <= ``max_step_m``, change of that step <= ``max_step_change_m``.
    Sensor: ``force_bias_N`` constant bias added to the measured force (noise and dropouts are the
    scenario's ``faults``). ``include_oracle``: a twin loop with the oracle policy under the same
    exploration (for ``cost_ratio_vs_oracle``). ``calibration_duration`` [s] of the PD run that
    measures the DOB design bounds (when ``dob.wbar``/``dbar`` are not given).
    ``fit_offset``: the force fit has a constant term (with its time trend), an unknown slowly varying
    force offset (the joint-torque estimate's pose-dependent model error) that the cost never sees.
    Robot contact mode only (``diagrams.wiring.robot_contact``): ``axes`` the learned world axes
    (subset of x, y, z; the others hold their set point), ``force_source`` "sensor" or
    "joint_torque" (None: the robot's default), ``frame`` the contact frame (None: the robot's end
    effector). ``feedforward_filter_hz`` [Hz]: first-order low-pass on the measured force before it is
    fed forward to the joint controller (None: fed forward as measured; the learner always reads
    the unfiltered force; docs/contact.md "The force fed forward"). ``reference_filter_hz`` [Hz]:
    the critically damped second-order smoother (``systems.reference.ReferenceSmoother``) between
    the learner's next reference and the IK (None: the IK follows the learner's reference; the
    learner relabels its action with the realized position either way; docs/contact.md).
    """

    alpha: float = 0.95
    warmup_steps: int = 400
    prior: float = 1e12
    ridge: float = 1e-12
    initial_gain: tuple = (0.0, 0.0)
    max_gain_K1: float = 1.0
    max_rejections: int = 2000
    max_state: float = 0.2
    force_model: str = "fitted"
    fit_memory_min: float = 20.0
    fit_memory_max: float = 500.0
    fit_target_rel_std: float = 0.02
    fit_trend_scale: float = 100.0
    exploration_n_sines: int = 8
    exploration_f_min_hz: float = 2.0
    exploration_f_max_hz: float = 20.0
    exploration_rms_m: float = 0.001
    exploration_gain_min: float = 0.3
    exploration_gain_max: float = 4.0
    exploration_force_target_N: float = 0.008
    exploration_seed: int = 0
    max_step_m: float = 0.003
    max_step_change_m: float = 0.001
    force_bias_N: float = 0.0
    include_oracle: bool = True
    calibration_duration: float = 30.0
    fit_offset: bool = False
    axes: object = ("x", "y", "z")     # names: checked by check_axes (the loader checks tuples as numbers)
    force_source: str | None = None
    frame: str | None = None
    feedforward_filter_hz: float | None = None
    reference_filter_hz: float | None = None

    def __post_init__(self) -> None:
        require_in_interval("contact.alpha", self.alpha, 0.0, 1.0, high_open=False)
        require_int("contact.warmup_steps", self.warmup_steps, 0)
        require_positive("contact.prior", self.prior)
        require_nonnegative("contact.ridge", self.ridge)
        gain = require_finite("contact.initial_gain", self.initial_gain)
        if gain.ndim != 1 or gain.size < 2:
            raise ValueError(f"contact.initial_gain must be (K1, K2, ...) with 1 + m entries, got {self.initial_gain}")
        if not abs(gain[0]) < float(self.max_gain_K1):
            raise ValueError(f"contact.initial_gain: K1 must satisfy |K1| < contact.max_gain_K1 = "
                             f"{self.max_gain_K1:g} (a stable initial policy), got {gain[0]:g}")
        object.__setattr__(self, "initial_gain", tuple(float(v) for v in gain))
        require_positive("contact.max_gain_K1", self.max_gain_K1)
        require_int("contact.max_rejections", self.max_rejections, 1)
        require_positive("contact.max_state", self.max_state)
        require_choice("contact.force_model", self.force_model, FORCE_MODELS)
        require_positive("contact.fit_memory_min", self.fit_memory_min)
        if not 1.0 < float(self.fit_memory_min) <= float(self.fit_memory_max):
            raise ValueError(f"contact.fit_memory_max must be >= contact.fit_memory_min > 1, got "
                             f"{self.fit_memory_min:g} .. {self.fit_memory_max:g}")
        require_positive("contact.fit_target_rel_std", self.fit_target_rel_std)
        require_positive("contact.fit_trend_scale", self.fit_trend_scale)
        require_int("contact.exploration_n_sines", self.exploration_n_sines, 1)
        require_positive("contact.exploration_f_min_hz", self.exploration_f_min_hz)
        if not float(self.exploration_f_max_hz) >= float(self.exploration_f_min_hz):
            raise ValueError(f"contact.exploration_f_max_hz must be >= contact.exploration_f_min_hz "
                             f"({self.exploration_f_min_hz:g}), got {self.exploration_f_max_hz:g}")
        require_nonnegative("contact.exploration_rms_m", self.exploration_rms_m)
        require_positive("contact.exploration_gain_min", self.exploration_gain_min)
        if not float(self.exploration_gain_max) >= float(self.exploration_gain_min):
            raise ValueError(f"contact.exploration_gain_max must be >= contact.exploration_gain_min "
                             f"({self.exploration_gain_min:g}), got {self.exploration_gain_max:g}")
        require_positive("contact.exploration_force_target_N", self.exploration_force_target_N)
        require_int("contact.exploration_seed", self.exploration_seed, 0)
        require_positive("contact.max_step_m", self.max_step_m)
        require_positive("contact.max_step_change_m", self.max_step_change_m)
        require_finite("contact.force_bias_N", self.force_bias_N)
        if not isinstance(self.include_oracle, bool):
            raise TypeError(f"contact.include_oracle must be true or false, got {self.include_oracle!r}")
        require_positive("contact.calibration_duration", self.calibration_duration)
        if not isinstance(self.fit_offset, bool):
            raise TypeError(f"contact.fit_offset must be true or false, got {self.fit_offset!r}")
        object.__setattr__(self, "axes", check_axes(self.axes))
        for name in ("feedforward_filter_hz", "reference_filter_hz"):
            if getattr(self, name) is not None:
                require_positive(f"contact.{name}", getattr(self, name))
        if self.force_source is not None:
            require_choice("contact.force_source", self.force_source, FORCE_SOURCES)
        if self.frame is not None and not (isinstance(self.frame, str) and self.frame):
            raise ValueError(f"contact.frame must be a frame name of the robot model, got {self.frame!r}")

    def check_sample_period(self, T: float) -> None:
        """Raise when the exploration band is not below the Nyquist frequency 1/(2T)."""
        nyquist = 0.5 / float(T)
        if not float(self.exploration_f_max_hz) < nyquist:
            raise ValueError(f"contact.exploration_f_max_hz must be below the Nyquist frequency 1/(2T) = "
                             f"{nyquist:g} Hz, got {self.exploration_f_max_hz:g}")
        for name in ("feedforward_filter_hz", "reference_filter_hz"):
            value = getattr(self, name)
            if value is not None and not float(value) < nyquist:
                raise ValueError(f"contact.{name} must be below the Nyquist frequency 1/(2T) = {nyquist:g} Hz, "
                                 f"got {value:g}")


# ----------------------------------------------------------------------------------------------
# Sampled contact model and the oracle
# ----------------------------------------------------------------------------------------------
def contact_transition(Ce: float, Ke: float, T: float) -> tuple[float, float]:
    """Averaged-force contact model of one sample: ``a = Ae' x + Be' fe`` (docs/theory.md §10).

    With the tip moving linearly from x to a over [kT, (k+1)T] and fe the force averaged over it,
    ``fe = -(Ce (a - x) / T + Ke (x + a) / 2)``; so with ``d = Ce/T + Ke/2``:
    ``Ae' = (Ce/T - Ke/2) / d``, ``Be' = -1 / d``.
    """
    Ce = float(require_positive("Ce", Ce))
    Ke = float(require_nonnegative("Ke", Ke))
    T = float(require_positive("T", T))
    d = Ce / T + 0.5 * Ke
    return (Ce / T - 0.5 * Ke) / d, -1.0 / d


def discounted_lqr_gain_cross(A, B, Q, R, N, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """Discounted LQR with a cross term: minimise ``sum gamma^k (x'Qx + 2 x'N u + u'R u)``,
    ``x+ = A x + B u``. Returns ``(K, P)`` with ``u = -K x`` (K shape (n_u, n)).

    Elimination of the cross term, ``u = v - R^-1 N' x``: the standard discounted problem on
    ``(A - B R^-1 N', B, Q - N R^-1 N', R)`` (solved by :func:`systems.qlearning.discounted_lqr_gain`),
    then ``K = (R + gamma B'PB)^-1 (gamma B'PA + N')``.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)
    Q = np.atleast_2d(np.asarray(Q, dtype=float))
    R = np.atleast_2d(np.asarray(R, dtype=float))
    N = np.asarray(N, dtype=float).reshape(A.shape[0], B.shape[1])
    RinvNt = np.linalg.solve(R, N.T)
    Q_reduced = Q - N @ RinvNt
    # the reduced weight is PSD but singular here (it is Sbar): round-off leaves eigenvalues of
    # -1e-15 that Drake's DARE refuses; clip them and add 1e-12 of the largest (gain change ~1e-12)
    values, vectors = np.linalg.eigh(0.5 * (Q_reduced + Q_reduced.T))
    values = np.maximum(values, 0.0) + 1e-12 * max(float(values.max()), 1e-300)
    Q_reduced = (vectors * values) @ vectors.T
    Q_reduced = 0.5 * (Q_reduced + Q_reduced.T)
    _, P = discounted_lqr_gain(A - B @ RinvNt, B, Q_reduced, R, gamma)
    K = np.linalg.solve(R + gamma * B.T @ P @ B, gamma * B.T @ P @ A + N.T)
    return K, P


def contact_lqr_data(Ce: float, Ke: float, T: float, S: float, R: float, Wd, Ud):
    """(A, B, Q, R_a, N) of the position-policy problem (docs/theory.md §10).

    State [x; sigma], input a, ``x+ = a``, ``sigma+ = Wd sigma``; ``fe = fx x + fa a`` with
    ``fx = -Ae'/Be'``, ``fa = 1/Be'``; stage cost ``S (x - Ud sigma)^2 + R fe^2`` gives
    ``Q = Sbar + R fx^2 e1 e1'``, ``R_a = R fa^2``, ``N = [R fx fa; 0]``.
    """
    Wd, Ud = exosystem_matrices(Wd, Ud)
    m = Wd.shape[0]
    Ae, Be = contact_transition(Ce, Ke, T)
    fx, fa = -Ae / Be, 1.0 / Be
    A = np.zeros((1 + m, 1 + m))
    A[1:, 1:] = Wd
    B = np.zeros((1 + m, 1))
    B[0, 0] = 1.0
    selector = np.hstack([np.ones((1, 1)), -Ud])
    Q = float(S) * selector.T @ selector
    Q[0, 0] += float(R) * fx * fx
    N = np.zeros((1 + m, 1))
    N[0, 0] = float(R) * fx * fa
    return A, B, Q, np.array([[float(R) * fa * fa]]), N


def contact_oracle_gain(Ce: float, Ke: float, T: float, S: float, R: float, gamma: float,
                        Wd=1.0, Ud=1.0) -> np.ndarray:
    """Frozen-time oracle policy gain K (1 + m,): ``a* = K eta = K1 x + K2 sigma`` (the learner's sign)."""
    A, B, Q, Ra, N = contact_lqr_data(Ce, Ke, T, S, R, Wd, Ud)
    unit = max(float(np.max(np.abs(Q))), float(Ra[0, 0]))      # the gain does not depend on the cost's unit:
    K, _ = discounted_lqr_gain_cross(A, B, Q / unit, Ra / unit, N / unit, gamma)   # O(1) numbers at any scale
    return -K.reshape(-1)


# ----------------------------------------------------------------------------------------------
# Force fit with a quadratic time trend
# ----------------------------------------------------------------------------------------------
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


# ----------------------------------------------------------------------------------------------
# The learner
# ----------------------------------------------------------------------------------------------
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
                 Wd=1.0, Ud=1.0):
        self.config = config if config is not None else ContactConfig()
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
        self._policy_map = _PolicyMap(self.basis, self.eta_basis)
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
        """``K = -H_aa^-1 H_a,eta`` when H_aa > 0, the minimised Q is positive semidefinite and
        |K1| < max_gain_K1; else None."""
        H = self.basis.to_matrix(theta)
        h_aa = H[-1, -1]
        if not (h_aa > 0.0 and np.all(np.isfinite(H))):
            return None
        K = -H[-1, :-1] / h_aa
        value = H[:-1, :-1] + np.outer(H[:-1, -1], K)
        if np.linalg.eigvalsh(0.5 * (value + value.T))[0] < -1e-9 * abs(np.trace(value)):
            return None
        if not abs(K[0]) < self.config.max_gain_K1:
            return None
        return K

    def update(self, state: np.ndarray, eta, a: float, fm: float, eta_next) -> np.ndarray:
        """One relabelled transition (eta [m] (1+m,), a [m], fm [N], eta_next [m]) -> new state."""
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


# ----------------------------------------------------------------------------------------------
# Exploration and reference limits
# ----------------------------------------------------------------------------------------------
class ContactExploration:
    """Exploration of the position reference: ``e(k) = rms g(k) s(k)`` per axis, s a unit-RMS sum of
    sines (:class:`systems.qlearning.ExplorationSignal`, kind "sines"), g in [g_min, g_max] adapted
    so that the force signal |w_u| rms(u) stays at the target (more exploration where the force
    barely depends on the motion). Gain state per axis: [g, mean u^2]."""

    state_size = 2

    def __init__(self, config: ContactConfig, T: float, n_axes: int):
        from systems.qlearning import ExplorationConfig, ExplorationSignal

        config.check_sample_period(T)
        self.config = config
        self.signal = ExplorationSignal(ExplorationConfig(
            kind="sines", seed=config.exploration_seed, n_sines=config.exploration_n_sines,
            f_min_hz=config.exploration_f_min_hz, f_max_hz=config.exploration_f_max_hz, sample_period=T,
            std=config.exploration_rms_m), n_axes)

    def initial_state(self) -> np.ndarray:
        return np.array([1.0, self.config.exploration_rms_m ** 2])

    def values(self, k: int, gains) -> np.ndarray:
        """e(k) per axis [m] for the per-axis gains g."""
        return self.config.exploration_rms_m * np.asarray(gains, float) * self.signal.unit(k)

    def update(self, state: np.ndarray, u: float, w_u: float, memory: float = 100.0) -> np.ndarray:
        config = self.config
        g, mean_u2 = float(state[0]), float(state[1])
        lam = 1.0 - 1.0 / memory
        mean_u2 = lam * mean_u2 + (1.0 - lam) * float(u) * float(u)
        signal = abs(float(w_u)) * math.sqrt(mean_u2)
        if signal > 0 and math.isfinite(signal):
            step = 0.01 * min(max(math.log(config.exploration_force_target_N / signal), -1.0), 1.0)
            g = min(max(g * math.exp(step), config.exploration_gain_min), config.exploration_gain_max)
        return np.array([g, mean_u2])


def limit_reference(previous: float, previous_step: float, target: float, max_step: float,
                    max_step_change: float) -> float:
    """Next reference from ``target`` with |step| <= max_step and |step - previous_step| <=
    max_step_change (the oracle's start-up step would ask ~20 N m of feed-forward otherwise)."""
    step = float(target) - float(previous)
    step = min(max(step, previous_step - max_step_change), previous_step + max_step_change)
    step = min(max(step, -max_step), max_step)
    new = float(previous) + step
    while abs(new - float(previous)) > max_step:   # round-off of the sum: stay within the limit exactly
        new = math.nextafter(new, float(previous))
    return new


__all__ = ["ContactAxisLearner", "ContactConfig", "ContactExploration", "FORCE_MODELS", "ForceFit",
           "contact_lqr_data", "contact_oracle_gain", "contact_transition", "discounted_lqr_gain_cross",
           "limit_reference"]
