"""Compiled per-sample kernels of the learners: the LSTD-Q statistics and solve, the policy map C(L),
the contact learner's force fit (recursive least squares with its time-trend shift).

Each kernel is the learner's numpy arithmetic written as loops over its few (2 to 14) entries and
compiled by numba (``@njit(cache=True)``: compiled once per machine, then loaded from numba's cache
beside this module or in ``NUMBA_CACHE_DIR``; ``systems.learner_kernels.warm_up`` compiles or loads
them and reports the time); the numpy code in the learners stays the reference
and the fallback. The learners choose per instance (``backend`` argument, default
:func:`default_backend`): ``"numba"`` when numba is importable and the environment variable
``IMPEDANCE_KERNELS`` is not ``numpy``, else ``"numpy"``. Why: at 2- to 14-element arrays a learner
update is numpy's per-call cost (~40 calls of 0.5-2 us), not arithmetic (docs/performance.md).

Agreement: element-wise steps are the same IEEE operations in the same order as the numpy code (no
fast-math, no contraction into fused multiply-adds); dot products and ``np.linalg.solve`` sum in
another order than numpy's BLAS/LAPACK, so a result may differ in its last bits, which the learners'
statistics (priors of 1e12) can amplify; tests/test_kernels.py states and checks the tolerances.

Kernels (all arrays float64, C-contiguous; every kernel returns new arrays or writes the arrays it is
given, as documented, and keeps nothing between calls):

- :func:`policy_map`: C(L) of :class:`systems.qlearning.qfunction.PolicyMap`.
- :func:`lstdq_step`: the statistics update and the solve of ``AxisLearner._update_statistics``
  (lstdq) and of ``ContactAxisLearner.update``.
- :func:`axis_update`: the whole ``AxisLearner.update`` (lstdq, m = 1).
- :func:`contact_update`: the whole ``ContactAxisLearner.update`` (m = 1), with
  :func:`force_fit_update` (``ForceFit.update``).
"""
from __future__ import annotations

import math
import os

import numpy as np

try:
    import numba
except ImportError:            # numba is a dependency; without it the numpy path runs
    numba = None

BACKENDS = ("numba", "numpy")
ENVIRONMENT_VARIABLE = "IMPEDANCE_KERNELS"


def default_backend() -> str:
    """``"numpy"`` when ``IMPEDANCE_KERNELS=numpy`` or numba is not importable, else ``"numba"``
    (ValueError naming the variable for any other value)."""
    value = os.environ.get(ENVIRONMENT_VARIABLE, "").strip().lower()
    if value not in ("", *BACKENDS):
        raise ValueError(f"{ENVIRONMENT_VARIABLE}: expected one of {list(BACKENDS)}, got {value!r}")
    if value == "numpy" or numba is None:
        return "numpy"
    return "numba"


def check_backend(backend: str | None) -> str:
    """``backend`` checked (None: :func:`default_backend`); ``"numba"`` without numba raises."""
    if backend is None:
        return default_backend()
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {list(BACKENDS)}, got {backend!r}")
    if backend == "numba" and numba is None:
        raise ValueError("backend: 'numba' is not installed (pip install numba), use 'numpy'")
    return backend


def _jit(function):
    return numba.njit(cache=True)(function) if numba is not None else function


def python_function(kernel):
    """The plain-Python function of a kernel (numba's ``py_func``; the function itself without numba):
    the numpy path runs the same statements, so each test has one home."""
    return getattr(kernel, "py_func", kernel)


@_jit
def policy_map(L, rows, cols, psi_rows, psi_cols):
    """C(L) (n_phi, n_psi) of :class:`systems.qlearning.qfunction.PolicyMap`:
    ``phi([eta; -L eta]) = C psi(eta)`` with M = [I; -L] ((q + 1) x q, q = len(L)):
    ``C[k, l] = M[i, a] M[j, b] + M[i, b] M[j, a]`` for a < b, ``M[i, a] M[j, a]`` for a = b
    (i, j = rows[k], cols[k]; a, b = psi_rows[l], psi_cols[l])."""
    q = L.shape[0]
    M = np.zeros((q + 1, q))
    for a in range(q):
        M[a, a] = 1.0
        M[q, a] = -L[a]
    n_phi, n_psi = rows.shape[0], psi_rows.shape[0]
    C = np.empty((n_phi, n_psi))
    for k in range(n_phi):
        i, j = rows[k], cols[k]
        for l in range(n_psi):
            a, b = psi_rows[l], psi_cols[l]
            if a == b:
                C[k, l] = M[i, a] * M[j, b]
            else:
                C[k, l] = M[i, a] * M[j, b] + M[i, b] * M[j, a]
    return C


@_jit
def lstdq_step(stats, z, eta_next, costs, alpha, gamma, L, rows, cols, psi_rows, psi_cols, ridge_scale,
               cost_weights):
    """One LSTD-Q step, the statistics ``stats`` (n, n + n_psi + n_c) written in place: with
    ``phi = z[rows] z[cols]``, ``psi = eta_next[psi_rows] eta_next[psi_cols]``,
    ``stats = alpha stats + phi [phi', psi', costs']``; then solves
    ``(G - gamma F C(L)' + trace * ridge_scale I) theta = c`` with G = stats[:, :n],
    F = stats[:, n:n + n_psi] and the cost column ``c = stats[:, n + n_psi:] @ cost_weights``.
    Returns (theta (n,), ok): ok False (theta zeros) when the system is singular or theta not finite."""
    n, n_psi, n_c = rows.shape[0], psi_rows.shape[0], costs.shape[0]
    phi = np.empty(n)
    for k in range(n):
        phi[k] = z[rows[k]] * z[cols[k]]
    psi = np.empty(n_psi)
    for k in range(n_psi):
        psi[k] = eta_next[psi_rows[k]] * eta_next[psi_cols[k]]
    for i in range(n):
        for j in range(n):
            stats[i, j] = stats[i, j] * alpha + phi[i] * phi[j]
        for j in range(n_psi):
            stats[i, n + j] = stats[i, n + j] * alpha + phi[i] * psi[j]
        for j in range(n_c):
            stats[i, n + n_psi + j] = stats[i, n + n_psi + j] * alpha + phi[i] * costs[j]
    C = policy_map(L, rows, cols, psi_rows, psi_cols)
    system = np.empty((n, n))
    trace = 0.0
    for i in range(n):
        for j in range(n):
            total = 0.0
            for a in range(n_psi):
                total += stats[i, n + a] * C[j, a]
            system[i, j] = stats[i, j] - gamma * total
        trace += system[i, i]
    for i in range(n):
        system[i, i] += trace * ridge_scale
    rhs = np.empty(n)
    for i in range(n):
        total = stats[i, n + n_psi] * cost_weights[0]
        for j in range(1, n_c):
            total += stats[i, n + n_psi + j] * cost_weights[j]
        rhs[i] = total
    theta = np.zeros(n)
    if not _solve(system, rhs, theta):
        return np.zeros(n), False
    total = 0.0
    for i in range(n):
        total += theta[i]
    if not math.isfinite(total):                 # as the numpy code: a finite sum, so finite entries
        return np.zeros(n), False
    return theta, True


# layout (int64) and settings (float64) of :func:`axis_update`, in this order
AXIS_LAYOUT = ("L", "LG", "THETA", "STATS", "FAST", "SLOW", "ALPHA", "SOFT", "SPREAD", "TREND", "evaluate_greedy",
               "adaptive")
AXIS_SETTINGS = ("S", "R", "gamma", "max_state", "ridge_scale", "alpha_min", "alpha_max", "soft_min", "soft_max",
                 "fast_window", "slow_window", "lag_target", "warmup_steps", "trend_start", "trend_gain",
                 "step_clip", "spread_window")


@_jit
def _dot(a, b):
    total = 0.0
    for i in range(a.shape[0]):
        total += a[i] * b[i]
    return total


@_jit
def _greedy_m1(theta, out):
    """``AxisLearner._greedy`` for m = 1 (six parameters) into ``out`` (2,); False when refused."""
    t00, t01, t02, t11, t12, t22 = theta[0], theta[1], theta[2], theta[3], theta[4], theta[5]
    if not t22 > 0.0:
        return False
    l0, l1 = 0.5 * t02 / t22, 0.5 * t12 / t22
    v00 = t00 - 0.5 * t02 * l0
    v11 = t11 - 0.5 * t12 * l1
    v01 = 0.5 * t01 - 0.5 * t02 * l1
    trace = v00 + v11
    if not (math.isfinite(trace) and trace >= 0.0 and v00 * v11 - v01 * v01 >= -1e-12 * trace * trace):
        return False
    out[0], out[1] = l0, l1
    return True


greedy_m1 = _greedy_m1   # public: the numpy path runs its Python function (systems.qlearning.learner)


@_jit
def _adapt_memory(new, layout, settings):
    """``AxisLearner._adapt_memory``: the drift filters in place; returns (alpha, soft)."""
    e = layout[1] - layout[0]
    fw, sw = settings[9], settings[10]
    L = new[layout[0]:layout[0] + e]
    fast = new[layout[4]:layout[4] + e]
    slow = new[layout[5]:layout[5] + e]
    lag = np.empty(e)
    for i in range(e):
        fast[i] += (L[i] - fast[i]) / fw
        slow[i] += (L[i] - slow[i]) / sw
        lag[i] = fast[i] - slow[i]
    norm = math.sqrt(_dot(L, L))
    drift = math.sqrt(_dot(lag, lag)) / (sw - fw)
    if not (norm > 0.0 and math.isfinite(drift)):
        return settings[5], settings[7]
    factor = 1.0 - drift / (settings[11] * norm) if drift > 0.0 else 1.0
    return min(max(factor, settings[5]), settings[6]), min(max(factor, settings[7]), settings[8])


@_jit
def _policy_step(new, greedy, layout, settings):
    """``AxisLearner._accept`` after an accepted greedy gain: the clipped (``_robust_step``) Holt step."""
    e = greedy.shape[0]
    L = new[layout[0]:layout[0] + e]
    trend = new[layout[9]:layout[9] + e]
    step = np.empty(e)
    for i in range(e):
        step[i] = greedy[i] - L[i] - trend[i]
    clip = settings[15]
    if math.isfinite(clip):
        size = math.sqrt(_dot(step, step))
        spread = new[layout[8]]
        if spread < 0.0:
            new[layout[8]] = size * size
        else:
            bound = clip * math.sqrt(spread)
            clipped = min(size, bound)
            new[layout[8]] = spread + (clipped * clipped - spread) / settings[16]
            if size > bound:
                for i in range(e):
                    step[i] = step[i] * (bound / size)
    soft = 1.0 - new[layout[7]]
    for i in range(e):
        step[i] = soft * step[i]
        L[i] += trend[i] + step[i]
    if new[0] >= settings[13]:
        for i in range(e):
            trend[i] += settings[14] * step[i]


@_jit
def axis_update(state, eta, fe, eta_next, layout, settings, rows, cols, psi_rows, psi_cols, selector):
    """``AxisLearner.update`` for method "lstdq" and m = 1 (module docstring; ``layout`` and
    ``settings`` in the order of :data:`AXIS_LAYOUT`, :data:`AXIS_SETTINGS`); returns the new state."""
    new = state.copy()
    p = eta.shape[0] + 1
    z = np.empty(p)
    z[:p - 1] = eta
    z[p - 1] = fe
    error = _dot(selector, z)
    r = settings[0] * error * error + settings[1] * fe * fe
    if not abs(eta_next[0]) <= settings[3]:
        new[1] = 3.0
    e = p - 1
    policy_force = -_dot(state[layout[0]:layout[0] + e], z[:p - 1])
    excited = abs(fe - policy_force) > 1e-9 * (abs(fe) + abs(policy_force))
    refusals = new[2]
    n, n_psi = rows.shape[0], psi_rows.shape[0]
    stats = new[layout[3]:layout[3] + n * (n + n_psi + 1)].reshape((n, n + n_psi + 1))
    start = layout[1] if layout[10] else layout[0]
    L = new[start:start + e].copy()
    costs = np.empty(1)
    costs[0] = r
    weights = np.ones(1)
    theta, ok = lstdq_step(stats, z, eta_next, costs, new[layout[6]], settings[2], L, rows, cols, psi_rows, psi_cols,
                           settings[4], weights)
    if not ok:
        if new[1] != 3.0:
            new[1] = 1.0
    else:
        if new[1] != 3.0:
            new[1] = 0.0
        new[layout[2]:layout[2] + n] = theta
        greedy = np.empty(e)
        if not _greedy_m1(theta, greedy):
            new[2] += 1.0
        else:
            new[layout[1]:layout[1] + e] = greedy
            new[2] = 0.0
            if new[0] + 1.0 >= settings[12]:
                _policy_step(new, greedy, layout, settings)
    if layout[11]:
        alpha, soft = _adapt_memory(new, layout, settings)
        new[layout[6]], new[layout[7]] = alpha, soft
    if not excited and new[2] > refusals:
        new[2] = refusals
    new[0] += 1.0
    return new


@_jit
def _solve(A, b, x):
    """x = A^-1 b by Gaussian elimination with partial pivoting (LAPACK dgesv's algorithm) on copies;
    False when a pivot is exactly zero."""
    n = b.shape[0]
    M = A.copy()
    y = b.copy()
    for k in range(n):
        pivot = k
        size = abs(M[k, k])
        for i in range(k + 1, n):
            if abs(M[i, k]) > size:
                pivot, size = i, abs(M[i, k])
        if size == 0.0:
            return False
        if pivot != k:
            for j in range(n):
                M[k, j], M[pivot, j] = M[pivot, j], M[k, j]
            y[k], y[pivot] = y[pivot], y[k]
        for i in range(k + 1, n):
            factor = M[i, k] / M[k, k]
            M[i, k] = factor
            for j in range(k + 1, n):
                M[i, j] -= factor * M[k, j]
            y[i] -= factor * y[k]
    for i in range(n - 1, -1, -1):
        total = y[i]
        for j in range(i + 1, n):
            total -= M[i, j] * x[j]
        x[i] = total / M[i, i]
    return True


@_jit
def _regularised_solve(M, b, x):
    """x = (M + trace(M) 1e-12 I)^-1 b (ForceFit's solve); False when singular."""
    d = b.shape[0]
    A = M.copy()
    trace = 0.0
    for i in range(d):
        trace += M[i, i]
    for i in range(d):
        A[i, i] += trace * 1e-12
    return _solve(A, b, x)


#: layout (int64) and settings (float64) of :func:`contact_update`, in this order
CONTACT_LAYOUT = ("K", "THETA", "STATS", "FIT", "fitted", "offset")
CONTACT_SETTINGS = ("max_state", "x_scale", "f_scale", "S_n", "R_n", "alpha", "gamma", "ridge", "warmup_steps",
                    "max_gain_K1", "memory_min", "memory_max", "target")


@_jit
def force_fit_update(fit, x, u, fm, shift, current, settings):
    """``ForceFit.update`` on its flat state ``fit`` [L, s2, count, M (d x d), b (d)], in place;
    returns (theta (d,), ok) of the updated fit (ok False: singular, theta zeros)."""
    d = shift.shape[0]
    p = current.shape[0]
    memory = fit[0]
    lam = 1.0 - 1.0 / memory
    M = fit[3:3 + d * d].reshape((d, d))
    b = fit[3 + d * d:3 + d * d + d]
    r = np.zeros(d)
    v = np.empty(p)
    v[0], v[1] = x, u
    if p > 2:
        v[2] = 1.0
    for k in range(p):
        r[current[k]] = v[k]
    prior = np.zeros(d)
    prediction = 0.0
    if _regularised_solve(M, b, prior):
        for k in range(p):
            prediction += prior[current[k]] * v[k]
    residual = fm - prediction                                   # a-priori residual
    SM = np.empty((d, d))
    for i in range(d):
        for j in range(d):
            total = 0.0
            for k in range(d):
                total += shift[i, k] * M[k, j]
            SM[i, j] = total
    for i in range(d):
        for j in range(d):
            total = 0.0
            for k in range(d):
                total += SM[i, k] * shift[j, k]
            M[i, j] = lam * total + r[i] * r[j]
    Sb = np.empty(d)
    for i in range(d):
        total = 0.0
        for k in range(d):
            total += shift[i, k] * b[k]
        Sb[i] = total
    for i in range(d):
        b[i] = lam * Sb[i] + r[i] * fm
    fit[2] += 1.0
    fit[1] = residual * residual if fit[2] <= 1 else lam * fit[1] + (1.0 - lam) * residual * residual
    theta = np.zeros(d)
    ok = _regularised_solve(M, b, theta)
    if not ok:
        theta = np.zeros(d)
    w_u = theta[current[1]]
    unit = np.zeros(d)
    unit[current[1]] = 1.0
    column = np.zeros(d)
    var_u = math.inf
    if _regularised_solve(M, unit, column):
        var_u = fit[1] * column[current[1]]
    if fit[2] > d and abs(w_u) > 0 and math.isfinite(var_u):
        rho = math.sqrt(max(var_u, 0.0)) / abs(w_u)
        step = 0.01 * min(max(math.log(max(rho, 1e-300) / settings[12]), -1.0), 1.0)
        fit[0] = min(max(memory * math.exp(step), settings[10]), settings[11])
    return theta, ok


@_jit
def _greedy_position(theta, out, tolerance, max_gain):
    """``ContactAxisLearner.greedy`` for m = 1 (z = [x, sigma, a], six parameters) into ``out`` (2,):
    K = -H_a,eta / H_aa when H_aa > 0, H finite, the minimised Q (2 x 2, its smallest eigenvalue in
    closed form) >= -tolerance |trace| and |K1| < max_gain; False when refused."""
    for i in range(6):
        if not math.isfinite(theta[i]):
            return False
    h00, h01, h02, h11, h12, h22 = theta[0], 0.5 * theta[1], 0.5 * theta[2], theta[3], 0.5 * theta[4], theta[5]
    if not h22 > 0.0:
        return False
    g0, g1 = h02 / h22, h12 / h22
    v00, v01, v10, v11 = h00 - h02 * g0, h01 - h02 * g1, h01 - h12 * g0, h11 - h12 * g1
    s01 = 0.5 * (v01 + v10)
    half = 0.5 * (v00 + v11)
    smallest = half - math.sqrt(0.25 * (v00 - v11) * (v00 - v11) + s01 * s01)
    if smallest < -tolerance * abs(v00 + v11):
        return False
    if not abs(g0) < max_gain:
        return False
    out[0], out[1] = -g0, -g1
    return True


@_jit
def contact_update(state, eta, a, fm, eta_next, layout, settings, rows, cols, psi_rows, psi_cols, selector, shift,
                   current):
    """``ContactAxisLearner.update`` for m = 1 (module docstring; ``layout`` and ``settings`` in the
    order of :data:`CONTACT_LAYOUT`, :data:`CONTACT_SETTINGS`); returns the new state."""
    new = state.copy()
    if not abs(eta_next[0]) <= settings[0]:
        new[1] = 3.0
    e = eta.shape[0]
    x_scale, f_scale = settings[1], settings[2]
    eta_n = np.empty(e)
    eta_next_n = np.empty(e)
    for i in range(e):
        eta_n[i] = eta[i] / x_scale
        eta_next_n[i] = eta_next[i] / x_scale
    x, a_n, fm_n = eta_n[0], a / x_scale, fm / f_scale
    u = a_n - x
    d = shift.shape[0]
    fit = new[layout[3]:layout[3] + 3 + d * d + d]
    fit_theta, _ = force_fit_update(fit, x, u, fm_n, shift, current, settings)
    offset = fit_theta[current[2]] if layout[5] else 0.0
    fm_true = fm_n - offset                                      # the offset is no force of the medium
    z = np.empty(e + 1)
    z[:e] = eta_n
    z[e] = a_n
    error = _dot(selector, eta_n)
    costs = np.empty(5)
    costs[0] = settings[3] * error * error
    costs[1] = settings[4] * fm_true * fm_true
    costs[2], costs[3], costs[4] = x * x, x * u, u * u
    weights = np.zeros(5)
    weights[0] = 1.0
    if layout[4]:
        wx, wu = fit_theta[current[0]], fit_theta[current[1]]
        weights[2], weights[3], weights[4] = settings[4] * (wx * wx), settings[4] * (2.0 * wx * wu), settings[4] * (wu * wu)
    else:
        weights[1] = 1.0
    n = rows.shape[0]
    n_psi = psi_rows.shape[0]
    stats = new[layout[2]:layout[2] + n * (n + n_psi + 5)].reshape((n, n + n_psi + 5))
    L = np.empty(e)
    for i in range(e):
        L[i] = -new[layout[0] + i]                               # z_next = [eta'; K eta'] = [I; -L] eta'
    theta, ok = lstdq_step(stats, z, eta_next_n, costs, settings[5], settings[6], L, rows, cols, psi_rows, psi_cols,
                           settings[7], weights)
    new[0] += 1.0
    if not ok:
        if new[1] != 3.0:
            new[1] = 1.0
        return new
    if new[1] != 3.0:
        new[1] = 0.0
    new[layout[1]:layout[1] + n] = theta
    if new[0] < settings[8]:
        return new
    K = np.empty(e)
    if not _greedy_position(theta, K, 1e-9, settings[9]):
        new[2] += 1.0
        return new
    new[2] = 0.0
    new[layout[0]:layout[0] + e] = K
    return new


__all__ = ["AXIS_LAYOUT", "AXIS_SETTINGS", "BACKENDS", "CONTACT_LAYOUT", "CONTACT_SETTINGS", "axis_update",
           "contact_update", "force_fit_update", "ENVIRONMENT_VARIABLE", "check_backend", "default_backend", "lstdq_step",
           "policy_map"]
