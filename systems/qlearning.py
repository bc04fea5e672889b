"""Impedance adaptation by Q-learning, per Cartesian axis (paper sections 3.1-3.2, eqs. 8-39).

Plain numpy math; the Drake block (``systems/impedance.py``) is a thin wrapper that stores the
flat state vectors of :class:`AxisLearner` and :class:`ExplorationScheduler` as discrete state.
Only :func:`discounted_lqr_gain` uses pydrake (``DiscreteAlgebraicRiccatiEquation``).

Per axis (the environment and the cost are decoupled per axis, docs/theory.md §4 / erratum E3):

- environment eq. (1): ``x(k+1) = Ae(k) x(k) + Be(k) fe(k)`` (unknown to the learner);
- exosystem eq. (7): ``sigma(k+1) = Wd sigma(k)``, ``xd = Ud sigma`` (sigma in R^m, known);
- augmented state eq. (12)-(14): ``eta = [x; sigma]`` (dim 1 + m), ``A = blkdiag(Ae, Wd)``,
  ``B = [Be; 0]``; weights eq. (13) ``Sbar = [[S, -S Ud], [-Ud' S, Ud' S Ud]]``, ``Rbar = R``;
- policy eq. (16)/(27): ``fe = -L eta`` (+ exploration), ``L = H_uu^-1 H_u,eta``;
- Q-function eq. (21): ``Q(eta, fe) = z' H z``, ``z = [eta; fe]`` (dim p = 2 + m), parametrised
  on the *unique* quadratic monomials of z (p(p+1)/2 of them, off-diagonal parameter = 2 H_ij);
  the paper's Kronecker basis z kron z has never-excited directions (erratum E3).
- discounted cost (erratum E2): ``sum gamma^i r``, ``r = eta' Sbar eta + R fe^2``, because with
  Wd = 1 the augmented pair is not stabilisable and the undiscounted cost is infinite.

Methods (:class:`LearnerConfig.method`):

- ``"lstdq"`` (default, docs/theory.md §4 / erratum E4): exponentially forgotten statistics
  ``G = sum alpha^(k-i) phi phi'``, ``F = sum alpha^(k-i) phi psi(eta_next)'``,
  ``c = sum alpha^(k-i) phi r``; each step LSTD-Q policy evaluation
  ``(G - gamma F C(L)') theta = c`` of the current greedy policy, then policy improvement with a
  low-pass ``L <- soft L + (1 - soft) L_greedy``, accepted only when ``H_uu > 0``. Default
  ``memory="adaptive"``: alpha and soft follow the measured drift of L, the step is clipped to a
  multiple of its running RMS and the low-pass carries a trend (Holt); docs/environment_study.md.
- ``"vi_stat"``: one value-iteration sweep per step on the same statistics,
  ``G theta_new = c + gamma F C(L)' theta_old``.
- ``"paper"``: the paper's per-step exponentially weighted RLS value iteration, eqs. (30)-(38),
  with the fixes of E3 (unique basis, per-axis learner, N square of the parameter dimension,
  scalar alpha in eq. 36) and the discount of E2. Fragile (docs/theory.md §4, erratum E4); kept so that users
  can see it (``scripts/study_exploration.py``, ``docs/exploration_study.md``).
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from systems.validation import (
    as_float_array,
    require_choice,
    require_finite,
    require_in_interval,
    require_int,
    require_nonnegative,
    require_positive,
    require_shape,
    require_square,
)

METHODS = ("lstdq", "vi_stat", "paper")
MEMORY_KINDS = ("fixed", "adaptive")
EXPLORATION_KINDS = ("scheduled", "white", "sines", "none")



# ----------------------------------------------------------------------------------------------
# Configuration
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LearnerConfig:
    """Q-learning settings for one axis. Defaults tuned in ``scripts/study_exploration.py`` and
    ``scripts/study_environments.py``.

    method: "lstdq" (default), "vi_stat" or "paper" (see the module docstring).
    gamma: discount in (0, 1) (erratum E2).
    S, R: tracking and force weights of eq. (9), S >= 0, R > 0.
    alpha: forgetting factor of the statistics / of the paper's EWRLS (eq. 34), in (0, 1]
        (lstdq / vi_stat: with ``memory="fixed"`` only).
    soft_update: low-pass of the policy, ``L <- soft L + (1 - soft) L_greedy``, in [0, 1)
        (lstdq / vi_stat with ``memory="fixed"``; the paper method applies the greedy gain
        directly, eq. 27).
    prior: c0 > 0. lstdq / vi_stat: the statistics start at ``G = I / c0`` (forgotten like the
        data, so it only matters for the first ~100 samples). G is in the SI units of the features
        (m^2, m N, N^2 products: ~1e-6 .. 1e-10 here), so c0 must be large: 1e12 (a weak prior);
        c0 = 1e4 .. 1e8 dominates the data during the warm-up and the first greedy gains
        destabilise the loop (measured). paper: initial covariance ``N(0) = c0 I`` and the reset
        value of eq. (38).
    warmup_steps: samples before the first policy change (the initial gain is applied meanwhile).
    covariance_cap: > 0 (inf allowed). lstdq / vi_stat: ridge ``mean(diag(M)) / cap`` added to
        the diagonal of the solved matrix M (the implied covariance is capped at ``cap`` times
        its natural scale; keeps the solve defined when the excitation stops). 1e12 leaves the
        solution unbiased; 1e8 biased the gain by ~1.6 % (measured).
    paper_reset_threshold: eq. (38): ``N <- c0 I`` when ``lambda_min(N) <= threshold`` (>= 0).
    paper_trace_cap: paper method only, not in the paper: also reset when ``trace(N) > cap``
        (default inf: as printed).
    initial_gain: L0, shape (1 + m,), default zeros (stable since Ae < 1, docs/theory.md §4 "Initial policy").
    max_gain: |L| above this is reported by :meth:`AxisLearner.diverged`.
    max_state: |x| [m] above this marks the learned loop as unstable (:meth:`AxisLearner.diverged`).
    max_rejections: consecutive samples whose candidate gain was refused (H_uu <= 0 or the minimised
        Q-function not positive) after which :meth:`AxisLearner.diverged` reports the learner stuck.
        Only excited samples count (applied force != the policy's force): without exploration the
        Q-function is not identifiable, the learner holds its gain and that is not a divergence.
    evaluate: policy whose Q-function LSTD-Q evaluates: "applied" (default: the low-passed gain
        actually in the loop, soft policy iteration; it is stabilising, so its Q-function exists)
        or "greedy" (the last accepted greedy gain). With the acceptance guard (H_uu > 0 and a
        positive semidefinite minimised Q) both give the same errors on the paper environment
        (docs/exploration_study.md); without the guard both lost the loop at start-up.
    memory: "adaptive" (default, lstdq / vi_stat; docs/environment_study.md): the forgetting factor
        and the soft-update factor follow the measured drift of the applied gain,
        ``factor = 1 - rho / lag_target`` (rho: relative drift per sample, from two low-passes of L
        with time constants ``drift_windows`` = (fast, slow) samples), alpha clipped to
        [alpha_min, alpha_max] and soft to [soft_min, soft_max]: short memory where the optimal gain
        moves, long memory (robust to poorly conditioned windows) where it does not. "fixed": the
        constant ``alpha`` and ``soft_update`` (the behaviour before the adaptive memory).
    step_clip: the policy step ``L_greedy - L`` is clipped to ``step_clip`` times its running RMS
        (time constant ``spread_window`` samples): isolated outliers of the greedy gain (a poorly
        conditioned window) move L little; inf disables the clip.
    trend_gain: the low-pass of the policy is Holt's linear filter: L also follows its own drift
        per sample (trend), updated by ``trend_gain`` times the step, which removes the low-pass's lag
        on a steadily moving optimum; 0 gives the plain low-pass. The trend starts after
        ``warmup_steps + 2 drift_windows[1]`` samples (not fitted to the start-up transient from L0).
    """

    method: str = "lstdq"
    gamma: float = 0.99
    S: float = 1.0
    R: float = 0.2
    alpha: float = 0.88
    soft_update: float = 0.95
    prior: float = 1e12
    warmup_steps: int = 20
    covariance_cap: float = 1e12
    paper_reset_threshold: float = 1e-10
    paper_trace_cap: float = math.inf
    initial_gain: tuple[float, ...] | None = None
    max_gain: float = 1e3
    max_state: float = 10.0
    max_rejections: int = 2000
    evaluate: str = "applied"
    memory: str = "adaptive"
    alpha_min: float = 0.85
    alpha_max: float = 0.95
    soft_min: float = 0.95
    soft_max: float = 0.98
    drift_windows: tuple[float, float] = (30.0, 150.0)
    lag_target: float = 1e-3
    step_clip: float = 2.0
    spread_window: float = 50.0
    trend_gain: float = 0.03

    def __post_init__(self) -> None:
        require_choice("method", self.method, METHODS)
        self._check_adaptive_memory()
        require_choice("evaluate", self.evaluate, ("applied", "greedy"))
        require_in_interval("gamma", self.gamma, 0.0, 1.0)
        require_nonnegative("S", self.S)
        require_positive("R", self.R)
        require_in_interval("alpha", self.alpha, 0.0, 1.0, high_open=False)
        require_in_interval("soft_update", self.soft_update, 0.0, 1.0, low_open=False)
        require_positive("prior", self.prior)
        require_int("warmup_steps", self.warmup_steps, 0)
        require_int("max_rejections", self.max_rejections, 1)
        cap = as_float_array("covariance_cap", self.covariance_cap)
        if cap.shape != () or not cap > 0 or math.isnan(float(cap)):
            raise ValueError(f"covariance_cap must be a scalar > 0 (inf allowed), got {self.covariance_cap}")
        require_nonnegative("paper_reset_threshold", self.paper_reset_threshold)
        trace_cap = as_float_array("paper_trace_cap", self.paper_trace_cap)
        if trace_cap.shape != () or not trace_cap > 0 or math.isnan(float(trace_cap)):
            raise ValueError(f"paper_trace_cap must be a scalar > 0 (inf allowed), got {self.paper_trace_cap}")
        require_positive("max_gain", self.max_gain)
        require_positive("max_state", self.max_state)
        for name in ("gamma", "S", "R", "alpha", "soft_update", "prior", "paper_reset_threshold", "max_gain",
                     "max_state"):
            if np.asarray(getattr(self, name)).shape != ():
                raise ValueError(f"{name} must be a scalar, got {getattr(self, name)!r}")
        if self.initial_gain is not None:
            gain = require_finite("initial_gain", self.initial_gain)
            if gain.ndim != 1:
                raise ValueError(f"initial_gain must be a 1-D tuple (1 + m values), got shape {gain.shape}")
            object.__setattr__(self, "initial_gain", tuple(float(v) for v in gain))

    def _check_adaptive_memory(self) -> None:
        require_choice("memory", self.memory, MEMORY_KINDS)
        for low, high in (("alpha_min", "alpha_max"), ("soft_min", "soft_max")):
            require_in_interval(low, getattr(self, low), 0.0, 1.0)
            require_in_interval(high, getattr(self, high), 0.0, 1.0)
            if getattr(self, high) < getattr(self, low):
                raise ValueError(f"{high} must be >= {low} ({getattr(self, low):g}), got {getattr(self, high):g}")
        windows = require_finite("drift_windows", self.drift_windows)
        if windows.shape != (2,) or not 1.0 <= windows[0] < windows[1]:
            raise ValueError(f"drift_windows must be (fast, slow) with 1 <= fast < slow, got {self.drift_windows}")
        object.__setattr__(self, "drift_windows", (float(windows[0]), float(windows[1])))
        require_positive("lag_target", self.lag_target)
        step_clip = as_float_array("step_clip", self.step_clip)
        if step_clip.shape != () or not step_clip > 0 or math.isnan(float(step_clip)):
            raise ValueError(f"step_clip must be a scalar > 0 (inf allowed), got {self.step_clip}")
        require_in_interval("spread_window", self.spread_window, 1.0, math.inf, low_open=False)
        require_in_interval("trend_gain", self.trend_gain, 0.0, 1.0, low_open=False, high_open=True)


@dataclass(frozen=True)
class ExplorationConfig:
    """Exploration force ``e(k) = a(k) u(k)`` added to the policy (docs/theory.md §4).

    kind: "scheduled" (default): u = w uniform in [-1, 1], ``a = target_step_m / |Be_hat|`` with
        Be_hat from a forgetting RLS fit of the measured x(k+1) on [x(k), fe(k), 1], clipped to
        [min_amplitude, max_amplitude]; "white": uniform w with fixed RMS ``std``; "sines": sum of
        ``n_sines`` sines (log-spaced in [f_min_hz, f_max_hz], random phases) with RMS ``std``;
        "none": no exploration.
    seed: seed of the exploration sequence (values depend only on (seed, k)).
    target_step_m: J, the position step per sample that the exploration aims at [m].
    min_amplitude, max_amplitude: clip of a(k) [N].
    rls_forgetting: forgetting of the Be_hat fit, in (0, 1].
    rls_prior: initial covariance of the Be_hat fit (> 0).
    rls_warmup_steps: samples at min_amplitude before a(k) follows Be_hat.
    std: RMS [N] for "white" / "sines".
    """

    kind: str = "scheduled"
    seed: int = 0
    target_step_m: float = 0.002
    min_amplitude: float = 0.001
    max_amplitude: float = 0.2
    rls_forgetting: float = 0.95
    rls_prior: float = 1e6
    rls_warmup_steps: int = 10
    std: float = 0.02
    n_sines: int = 20
    f_min_hz: float = 0.2
    f_max_hz: float = 10.0
    sample_period: float = 0.01

    def __post_init__(self) -> None:
        require_choice("kind", self.kind, EXPLORATION_KINDS)
        require_int("seed", self.seed, 0)
        require_positive("target_step_m", self.target_step_m)
        require_positive("min_amplitude", self.min_amplitude)
        require_positive("max_amplitude", self.max_amplitude)
        if self.max_amplitude < self.min_amplitude:
            raise ValueError(
                f"max_amplitude must be >= min_amplitude ({self.min_amplitude:g}), got {self.max_amplitude:g}"
            )
        require_in_interval("rls_forgetting", self.rls_forgetting, 0.0, 1.0, high_open=False)
        require_positive("rls_prior", self.rls_prior)
        require_int("rls_warmup_steps", self.rls_warmup_steps, 0)
        require_nonnegative("std", self.std)
        require_int("n_sines", self.n_sines, 1)
        require_positive("f_min_hz", self.f_min_hz)
        require_positive("sample_period", self.sample_period)
        require_positive("f_max_hz", self.f_max_hz)
        if self.f_max_hz < self.f_min_hz:
            raise ValueError(f"f_max_hz must be >= f_min_hz ({self.f_min_hz:g}), got {self.f_max_hz:g}")


# ----------------------------------------------------------------------------------------------
# Problem data (eqs. 12-15) and the LQR reference
# ----------------------------------------------------------------------------------------------
def exosystem_matrices(Wd: object, Ud: object) -> tuple[np.ndarray, np.ndarray]:
    """Validate (Wd, Ud) of eq. (7): Wd (m, m), Ud (1, m) (a scalar Wd/Ud means m = 1)."""
    Wd_array = require_finite("Wd", Wd)
    if Wd_array.ndim == 0:
        Wd_array = Wd_array.reshape(1, 1)
    Wd_array = require_square("Wd", Wd_array)
    m = Wd_array.shape[0]
    Ud_array = require_finite("Ud", Ud)
    if Ud_array.ndim == 0:
        Ud_array = Ud_array.reshape(1, 1)
    elif Ud_array.ndim == 1:
        Ud_array = Ud_array.reshape(1, -1)
    require_shape("Ud", Ud_array, (1, m))
    return Wd_array, Ud_array


def augmented_system(Ae: float, Be: float, Wd: object) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (13)-(14): ``A = blkdiag(Ae, Wd)``, ``B = [Be; 0]`` (shapes (1+m, 1+m), (1+m, 1))."""
    Wd_array = require_finite("Wd", Wd)
    Wd_array = require_square("Wd", Wd_array.reshape(1, 1) if Wd_array.ndim == 0 else Wd_array)
    m = Wd_array.shape[0]
    A = np.zeros((1 + m, 1 + m))
    A[0, 0] = float(require_finite("Ae", Ae))
    A[1:, 1:] = Wd_array
    B = np.zeros((1 + m, 1))
    B[0, 0] = float(require_finite("Be", Be))
    return A, B


def augmented_weights(S: float, R: float, Ud: object) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (13): ``Sbar = [[S, -S Ud], [-Ud' S, Ud' S Ud]]`` ((1+m, 1+m)), ``Rbar = [[R]]``."""
    S = float(require_nonnegative("S", S))
    R = float(require_positive("R", R))
    Ud_array = require_finite("Ud", Ud).reshape(1, -1)
    selector = np.hstack([np.ones((1, 1)), -Ud_array])   # x - Ud sigma = selector @ eta
    return S * selector.T @ selector, np.array([[R]])


def stage_cost(eta: np.ndarray, fe: float, Sbar: np.ndarray, R: float) -> float:
    """Eq. (15)/(17): ``r = eta' Sbar eta + fe' R fe``."""
    eta = np.asarray(eta, dtype=float)
    fe_value = float(np.asarray(fe, dtype=float).reshape(-1)[0])
    R_value = float(np.asarray(R, dtype=float).reshape(-1)[0])
    return float(eta @ Sbar @ eta + R_value * fe_value * fe_value)


def _require_riccati_solvable(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, gamma: float) -> None:
    """PBH tests before calling Drake (which terminates the interpreter with SystemExit otherwise).

    (A, B) must be stabilisable and (A, Q) detectable: no eigenvalue |lambda| >= 1 of A may be
    uncontrollable / unobservable. With Wd = 1 and gamma = 1 the set-point mode lambda = 1 is not
    controllable (erratum E2).
    """
    n = A.shape[0]
    if not np.all(np.linalg.eigvalsh(0.5 * (Q + Q.T)) >= -1e-12 * max(1.0, np.abs(Q).max())):
        raise ValueError(f"Q must be positive semidefinite, got {Q.tolist()}")
    if not np.all(np.linalg.eigvalsh(0.5 * (R + R.T)) > 0):
        raise ValueError(f"R must be positive definite, got {R.tolist()}")
    tolerance = 1e-9 * max(1.0, np.abs(A).max(), np.abs(B).max(), np.abs(Q).max())
    for value in np.linalg.eigvals(A):
        if abs(value) < 1.0 - 1e-12:
            continue
        shifted = A - value * np.eye(n)
        if np.linalg.matrix_rank(np.hstack([shifted, B]), tol=tolerance) < n:
            raise ValueError(
                f"(sqrt(gamma) A, sqrt(gamma) B) must be stabilisable: the mode lambda = {value:.6g} of "
                f"sqrt(gamma) A is uncontrollable (gamma = {gamma:g}); with Wd = 1 use gamma < 1 (erratum E2)"
            )
        if np.linalg.matrix_rank(np.vstack([shifted, Q]), tol=tolerance) < n:
            raise ValueError(
                f"(sqrt(gamma) A, Q) must be detectable: the mode lambda = {value:.6g} is unobservable in Q "
                f"(gamma = {gamma:g})"
            )


def discounted_lqr_gain(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: object, gamma: float
) -> tuple[np.ndarray, np.ndarray]:
    """Frozen-time optimal gain of the discounted cost (erratum E2).

    Solves the DARE of ``(sqrt(gamma) A, sqrt(gamma) B, Q, R)`` with
    ``pydrake.math.DiscreteAlgebraicRiccatiEquation`` and returns ``(L, P)`` with
    ``fe = -L eta``, ``L = gamma (R + gamma B'PB)^-1 B'PA`` (eq. 20 with the discount), L of shape
    (n,) for a single input, else (n_u, n).
    """
    from pydrake.math import DiscreteAlgebraicRiccatiEquation

    gamma = require_in_interval("gamma", gamma, 0.0, 1.0, high_open=False)
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)
    R_matrix = np.atleast_2d(np.asarray(R, dtype=float))
    root = math.sqrt(gamma)
    Q = np.asarray(Q, dtype=float)
    _require_riccati_solvable(root * A, root * B, Q, R_matrix, gamma)
    P = DiscreteAlgebraicRiccatiEquation(root * A, root * B, Q, R_matrix)
    L = np.linalg.solve(R_matrix + gamma * B.T @ P @ B, gamma * B.T @ P @ A)
    return (L[0] if L.shape[0] == 1 else L), P


def exogenous_lqr_gain(Ae: float, Be: float, Wd: np.ndarray, Ud: np.ndarray, S: float, R: float,
                       gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """Closed form of :func:`discounted_lqr_gain` for the structure of eq. (12)-(14) (fast path).

    ``A = blkdiag(Ae, Wd)``, ``B = [Be; 0]``, ``Q = Sbar`` (eq. 13), ``R`` scalar, discount gamma < 1.
    With ``a = sqrt(g) Ae``, ``b = sqrt(g) Be``, ``W = sqrt(g) Wd`` the DARE splits into blocks:

    - ``p = P_xx`` solves the scalar DARE ``b^2 p^2 + (R - S b^2 - a^2 R) p - S R = 0`` (positive
      root, evaluated in the cancellation-free form);
    - ``P_xs (I - c W) = -S Ud`` with ``c = a R / (R + b^2 p)`` the (scaled) closed-loop pole of x;
    - ``P_ss - W' P_ss W = S Ud' Ud - b^2 / (R + b^2 p) W' P_xs' P_xs W`` (Stein equation);

    and ``L = [a b p, b P_xs W] / (R + b^2 p)``. The exosystem modes are uncontrollable but strictly
    inside the unit circle after the discount (|eig Wd| <= 1, gamma < 1), and the x mode is
    controllable (Be != 0), so the stabilising solution exists whenever ``S > 0`` or
    ``|a| < 1``; otherwise this raises and :func:`discounted_lqr_gain` should be used. Agrees with
    Drake's ``DiscreteAlgebraicRiccatiEquation`` to round-off (``tests/test_speed_invariance.py``).
    Returns ``(L (1+m,), P (1+m, 1+m))``.
    """
    g = float(gamma)
    if not 0.0 < g < 1.0:
        raise ValueError(f"exogenous_lqr_gain needs 0 < gamma < 1, got {gamma}")
    root = math.sqrt(g)
    a = root * float(Ae)
    b = root * float(Be)
    S = float(S)
    R = float(R)
    if b == 0.0 or not (S > 0.0 or abs(a) < 1.0):
        raise ValueError("exogenous_lqr_gain: no stabilising solution by the closed form (Be = 0, or S = 0 "
                         "with |sqrt(gamma) Ae| >= 1); use discounted_lqr_gain")
    b2 = b * b
    linear = R - S * b2 - a * a * R
    disc = math.sqrt(linear * linear + 4.0 * b2 * S * R)
    if linear > 0.0:
        p = 2.0 * S * R / (linear + disc)
    else:
        p = (disc - linear) / (2.0 * b2)
    denominator = R + b2 * p
    c = a * R / denominator
    Wd = np.asarray(Wd, dtype=float)
    Ud = np.asarray(Ud, dtype=float).reshape(1, -1)
    m = Wd.shape[0]
    if m == 1:
        w = root * float(Wd[0, 0])
        ud = float(Ud[0, 0])
        pxs = -S * ud / (1.0 - c * w)
        pss = (S * ud * ud - b2 / denominator * w * w * pxs * pxs) / (1.0 - w * w)
        P = np.array([[p, pxs], [pxs, pss]])
        L = np.array([a * b * p / denominator, b * pxs * w / denominator])
        return L, P
    W = root * Wd
    eye = np.eye(m)
    pxs = np.linalg.solve((eye - c * W).T, (-S * Ud).reshape(-1))                 # row vector as 1-D
    v = pxs @ W
    rhs = S * Ud.T @ Ud - (b2 / denominator) * np.outer(v, v)
    pss = scipy.linalg.solve_discrete_lyapunov(W.T, rhs)                       # P_ss = W' P_ss W + rhs
    pss = 0.5 * (pss + pss.T)
    P = np.zeros((1 + m, 1 + m))
    P[0, 0] = p
    P[0, 1:] = P[1:, 0] = pxs
    P[1:, 1:] = pss
    L = np.concatenate(([a * b * p], b * v)) / denominator
    return L, P


def lqr_q_matrix(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: float, gamma: float) -> np.ndarray:
    """The optimal H of eq. (23) with the discount (reference for tests / the study)."""
    _, P = discounted_lqr_gain(A, B, Q, R, gamma)
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)
    top = np.hstack([gamma * A.T @ P @ A + Q, gamma * A.T @ P @ B])
    bottom = np.hstack([gamma * B.T @ P @ A, gamma * B.T @ P @ B + np.atleast_2d(R)])
    return np.vstack([top, bottom])


# ----------------------------------------------------------------------------------------------
# Quadratic basis (erratum E3: unique monomials, not z kron z)
# ----------------------------------------------------------------------------------------------
class QuadraticBasis:
    """Unique quadratic monomials ``z_i z_j`` (i <= j) of z in R^p: ``z' H z = features(z) . theta``.

    ``theta`` holds H_ii for the squares and 2 H_ij for the cross terms.
    """

    def __init__(self, p: int) -> None:
        self.p = require_int("p", p, 1)
        self.rows, self.cols = np.triu_indices(self.p)
        self.size = self.rows.size
        self.off_diagonal = self.rows != self.cols
        self._to_h = np.where(self.off_diagonal, 0.5, 1.0)
        self._from_h = np.where(self.off_diagonal, 2.0, 1.0)
        position = np.empty((self.p, self.p), dtype=np.intp)      # basis index of H_ij and H_ji
        position[self.rows, self.cols] = np.arange(self.size)
        position[self.cols, self.rows] = np.arange(self.size)
        self._gather = position.reshape(-1)

    def features(self, z: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=float)
        return z[self.rows] * z[self.cols]

    def to_matrix(self, theta: np.ndarray) -> np.ndarray:
        values = np.asarray(theta, dtype=float) * self._to_h
        return values[self._gather].reshape(self.p, self.p)

    def from_matrix(self, H: np.ndarray) -> np.ndarray:
        H = np.asarray(H, dtype=float)
        symmetric = 0.5 * (H + H.T)
        return symmetric[self.rows, self.cols] * self._from_h


def _norm(vector: np.ndarray) -> float:
    """Euclidean norm of a real 1-D array, ``sqrt(v . v)``: what ``np.linalg.norm`` computes for it (same
    dot, same correctly rounded sqrt, so the same bits) without its Python-level dispatch (~2 us)."""
    return math.sqrt(float(vector.dot(vector)))


class _PolicyMap:
    """C(L): the basis of z = [eta; -L eta] as a linear map of the basis psi(eta).

    ``phi([eta; -L eta]) = C(L) psi(eta)``, C of shape (n_phi, n_psi); z = M eta with
    M = [I; -L], so the coefficient of eta_a eta_b in z_i z_j is M_ia M_jb + M_ib M_ja (a < b) or
    M_ia M_ja (a = b).
    """

    def __init__(self, phi_basis: QuadraticBasis, psi_basis: QuadraticBasis) -> None:
        q = psi_basis.p
        self.M = np.zeros((phi_basis.p, q))
        self.M[:q, :q] = np.eye(q)
        I, J = phi_basis.rows[:, None], phi_basis.cols[:, None]
        A, B = psi_basis.rows[None, :], psi_basis.cols[None, :]
        shape = (phi_basis.size, psi_basis.size)
        # flat indices of M_ia, M_jb, M_ib, M_ja, gathered in one fancy-indexing call
        self._index = np.stack([np.broadcast_to(I * q + A, shape), np.broadcast_to(J * q + B, shape),
                                np.broadcast_to(I * q + B, shape), np.broadcast_to(J * q + A, shape)])
        self._off = psi_basis.off_diagonal[None, :].astype(float)
        self._flat = self.M.reshape(-1)

    def matrix(self, L: np.ndarray) -> np.ndarray:
        self.M[-1, :] = L
        self.M[-1, :] *= -1.0
        v = self._flat[self._index]
        v[2] *= v[3]
        v[2] *= self._off
        v[0] *= v[1]
        v[0] += v[2]
        return v[0]


# ----------------------------------------------------------------------------------------------
# Exploration
# ----------------------------------------------------------------------------------------------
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
        new = state.copy()
        new[self._COUNT] += 1.0
        if self.config.kind != "scheduled":
            return new
        lam = self.config.rls_forgetting
        _, b0, b1, b2, p00, p01, p02, p10, p11, p12, p20, p21, p22 = state.tolist()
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
        new[1:] = (b0 + g0 * residual, b1 + g1 * residual, b2 + g2 * residual,
                   p00, p01, p02, p01, p11, p12, p02, p12, p22)
        trace = p00 + p11 + p22
        if not (math.isfinite(trace) and trace < 1e3 * self.config.rls_prior and math.isfinite(new[2])):
            new[self._P] = (self.config.rls_prior * np.eye(3)).reshape(-1)   # restart the fit
            if not np.all(np.isfinite(new[self._BETA])):
                new[self._BETA] = 0.0
        return new


# ----------------------------------------------------------------------------------------------
# The learner
# ----------------------------------------------------------------------------------------------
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

    def __init__(self, config: LearnerConfig | None = None, Wd: object = 1.0, Ud: object = 1.0) -> None:
        self.config = config if config is not None else LearnerConfig()
        self.Wd, self.Ud = exosystem_matrices(Wd, Ud)
        self.m = self.Wd.shape[0]
        self.n_eta = 1 + self.m
        self.p = 2 + self.m
        self.basis = QuadraticBasis(self.p)
        self.eta_basis = QuadraticBasis(self.n_eta)
        self.n = self.basis.size
        self.n_psi = self.eta_basis.size
        self._policy_map = _PolicyMap(self.basis, self.eta_basis)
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
        self._z = np.zeros(self.p)
        self._selector = np.zeros(self.p)           # x - Ud sigma = selector . z
        self._selector[0] = 1.0
        self._selector[1:-1] = -self.Ud[0]
        self._ridge_scale = 1.0 / (self.n * self.config.covariance_cap)
        self._row = np.zeros(self.n + self.n_psi + 1)
        self._rows_list = self.basis.rows.tolist()
        self._cols_list = self.basis.cols.tolist()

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
    def update(self, state: np.ndarray, eta: np.ndarray, fe: float, eta_next: np.ndarray) -> np.ndarray:
        new = np.array(state, dtype=float)       # copy: update is a pure function of its inputs
        fe = float(fe)
        z = self._z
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
        """Policy improvement eq. (27), ``L = H_uu^-1 H_u,eta``, or None when the estimate is unusable.

        Accepted only if H_uu > 0, everything is finite and the minimised Q-function
        ``eta' (H_ee - H_eu H_uu^-1 H_ue) eta`` (a cost-to-go, so >= 0) is positive semidefinite.
        """
        if self.n_eta == 2:
            t00, t01, t02, t11, t12, t22 = theta.tolist()
            if not t22 > 0.0:
                return None
            l0, l1 = 0.5 * t02 / t22, 0.5 * t12 / t22
            v00 = t00 - 0.5 * t02 * l0
            v11 = t11 - 0.5 * t12 * l1
            v01 = 0.5 * t01 - 0.5 * t02 * l1
            trace = v00 + v11
            if not (math.isfinite(trace) and trace >= 0.0 and v00 * v11 - v01 * v01 >= -1e-12 * trace * trace):
                return None
            return np.array((l0, l1))
        H = self.basis.to_matrix(theta)
        h_uu = H[-1, -1]
        if not (h_uu > 0.0 and np.all(np.isfinite(H))):
            return None
        greedy = H[-1, :-1] / h_uu
        value = H[:-1, :-1] - np.outer(H[:-1, -1], greedy)
        if np.linalg.eigvalsh(0.5 * (value + value.T))[0] < -1e-12 * abs(np.trace(value)):
            return None
        return greedy

    def _update_statistics(self, new: np.ndarray, phi: np.ndarray, r: float, eta_next: np.ndarray) -> None:
        config = self.config
        alpha = new[self._ALPHA]
        n = self.n
        stats = new[self._STATS].reshape(n, self._stats_width)
        row = self._row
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


__all__ = [
    "AxisLearner",
    "ExplorationConfig",
    "ExplorationScheduler",
    "ExplorationSequence",
    "ExplorationSignal",
    "LearnerConfig",
    "QuadraticBasis",
    "augmented_system",
    "augmented_weights",
    "discounted_lqr_gain",
    "exogenous_lqr_gain",
    "exosystem_matrices",
    "lqr_q_matrix",
    "stage_cost",
]
