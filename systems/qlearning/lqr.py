"""The augmented problem of one axis (eqs. 12-15) and its discounted LQR reference (eqs. 19-23, erratum E2).

Plain numpy; only :func:`discounted_lqr_gain` uses pydrake (``DiscreteAlgebraicRiccatiEquation``).
:func:`exogenous_lqr_gain` is its closed form for the block structure of eqs. (12)-(14) (the fast path of
``systems.impedance.LqrImpedance``); :func:`systems.contact_learning.discounted_lqr_gain_cross` reduces the
contact mode's cross-term problem to :func:`discounted_lqr_gain`.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from systems.validation import (
    require_finite,
    require_in_interval,
    require_nonnegative,
    require_positive,
    require_shape,
    require_square,
)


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


def axis_lqr_gain(Ae: float, Be: float, Wd: object, Ud: object, S: float, R: float,
                  gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """The frozen-time discounted LQR gain of one axis of eq. (12)-(15) (eq. 20, erratum E2): ``(L (1+m,),
    P (1+m, 1+m))`` with ``fe = -L eta``. The block-structured closed form :func:`exogenous_lqr_gain` when
    gamma < 1 (stabilisability is structural there: Be != 0 and sqrt(gamma) |eig Wd| < 1, so no PBH test),
    else (or when the closed form has no solution) the general :func:`discounted_lqr_gain`. The one design
    of the LQR twin (``systems.impedance.LqrImpedance``) and of the constant impedances
    (``systems.fixed_impedance``). ``Wd`` (m, m) and ``Ud`` (1, m) as :func:`exosystem_matrices` returns them
    (not re-validated here: the LQR twin calls this at every new sample)."""
    if float(gamma) < 1.0:
        try:
            return exogenous_lqr_gain(Ae, Be, Wd, Ud, S, R, gamma)
        except ValueError:
            pass
    A, B = augmented_system(Ae, Be, Wd)
    Sbar, Rbar = augmented_weights(S, R, Ud)
    L, P = discounted_lqr_gain(A, B, Sbar, Rbar, gamma)
    return np.asarray(L, dtype=float).reshape(-1), P


def lqr_q_matrix(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: float, gamma: float) -> np.ndarray:
    """The optimal H of eq. (23) with the discount (reference for tests / the study)."""
    _, P = discounted_lqr_gain(A, B, Q, R, gamma)
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)
    top = np.hstack([gamma * A.T @ P @ A + Q, gamma * A.T @ P @ B])
    bottom = np.hstack([gamma * B.T @ P @ A, gamma * B.T @ P @ B + np.atleast_2d(R)])
    return np.vstack([top, bottom])

__all__ = ["augmented_system", "augmented_weights", "axis_lqr_gain", "discounted_lqr_gain", "exogenous_lqr_gain",
           "exosystem_matrices", "lqr_q_matrix", "stage_cost"]
