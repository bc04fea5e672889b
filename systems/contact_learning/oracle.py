"""The sampled contact model and the contact mode's oracle (docs/theory.md §10): the averaged-force
transition of one sample (:func:`contact_transition`), the position-policy LQR data with its cross term
(:func:`contact_lqr_data`), the discounted LQR with a cross term (:func:`discounted_lqr_gain_cross`, reduced
to :func:`systems.qlearning.discounted_lqr_gain`) and the frozen-time oracle gain (:func:`contact_oracle_gain`).
"""
from __future__ import annotations

import math

import numpy as np

from systems.qlearning.lqr import augmented_weights, discounted_lqr_gain, exogenous_lqr_gain, exosystem_matrices
from systems.validation import require_nonnegative, require_positive


def _scalar(name: str, value, strict: bool) -> float:
    """``value`` checked > 0 (``strict``) or >= 0 as a float: plain finite floats directly (the oracle's
    per-sample path), anything else through :func:`systems.validation.require_positive` /
    ``require_nonnegative`` (their messages)."""
    if type(value) is float and math.isfinite(value) and (value > 0.0 if strict else value >= 0.0):
        return value
    return float(require_positive(name, value) if strict else require_nonnegative(name, value))


def _exosystem(Wd, Ud) -> tuple[np.ndarray, np.ndarray]:
    """(Wd, Ud) of :func:`systems.qlearning.exosystem_matrices`; float arrays of shapes (m, m), (1, m)
    with a finite sum (so finite entries) are taken as they are."""
    if (isinstance(Wd, np.ndarray) and isinstance(Ud, np.ndarray) and Wd.dtype == float and Ud.dtype == float
            and Wd.ndim == 2 and Wd.shape[0] == Wd.shape[1] == Ud.shape[-1] and Ud.shape[0] == 1 and Ud.ndim == 2
            and math.isfinite(float(Wd.sum()) + float(Ud.sum()))):
        return Wd, Ud
    return exosystem_matrices(Wd, Ud)


def contact_transition(Ce: float, Ke: float, T: float) -> tuple[float, float]:
    """Averaged-force contact model of one sample: ``a = Ae' x + Be' fe`` (docs/theory.md §10).

    With the tip moving linearly from x to a over [kT, (k+1)T] and fe the force averaged over it,
    ``fe = -(Ce (a - x) / T + Ke (x + a) / 2)``; so with ``d = Ce/T + Ke/2``:
    ``Ae' = (Ce/T - Ke/2) / d``, ``Be' = -1 / d``.
    """
    Ce, Ke, T = _scalar("Ce", Ce, True), _scalar("Ke", Ke, False), _scalar("T", T, True)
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
    Q = augmented_weights(S, R, Ud)[0]                     # Sbar of eq. (13)
    Q[0, 0] += float(R) * fx * fx
    N = np.zeros((1 + m, 1))
    N[0, 0] = float(R) * fx * fa
    return A, B, Q, np.array([[float(R) * fa * fa]]), N


def contact_oracle_gain(Ce: float, Ke: float, T: float, S: float, R: float, gamma: float,
                        Wd=1.0, Ud=1.0) -> np.ndarray:
    """Frozen-time oracle policy gain K (1 + m,): ``a* = K eta = K1 x + K2 sigma`` (the learner's sign).

    The cross term of :func:`contact_lqr_data` eliminates exactly: with ``u = v - N' x / R_a`` the
    reduced state matrix is ``blkdiag(Ae', Wd)`` (``-fx / fa = Ae'``), the reduced weight is Sbar
    itself (``R fx^2 - (R fx fa)^2 / (R fa^2) = 0``) and B = e1: the structure of eq. (12)-(14), whose
    DARE :func:`systems.qlearning.exogenous_lqr_gain` solves in closed form; then
    ``K = (R_a + gamma P_xx)^-1 [N_x, gamma P_xs Wd]`` (``A`` has a zero first column). Where the
    closed form does not apply (gamma = 1, or S = 0 with |sqrt(gamma) Ae'| >= 1) the general
    :func:`discounted_lqr_gain_cross` (Drake's DARE) is used. Agrees with SciPy's DARE with the cross
    term to 1e-10 relative (tests/test_contact_learning.py)."""
    Wd, Ud = _exosystem(Wd, Ud)
    Ae, Be = contact_transition(Ce, Ke, T)
    S, R = _scalar("S", S, False), _scalar("R", R, True)
    fx, fa = -Ae / Be, 1.0 / Be
    Ra, Nx = R * fa * fa, R * fx * fa
    # the gain does not depend on the cost's unit: O(1) numbers at any scale (max |entry| of Q, R_a)
    unit = max(S + R * fx * fx, S * float(np.max(np.abs(Ud))), S * float(np.max(Ud * Ud)), Ra)
    try:
        _, P = exogenous_lqr_gain(Ae, 1.0, Wd, Ud, S / unit, Ra / unit, gamma)
    except ValueError:
        A, B, Q, Ra_matrix, N = contact_lqr_data(Ce, Ke, T, S, R, Wd, Ud)
        K, _ = discounted_lqr_gain_cross(A, B, Q / unit, Ra_matrix / unit, N / unit, gamma)
        return -K.reshape(-1)
    K = np.concatenate(([Nx / unit], gamma * (P[0, 1:] @ Wd))) / (Ra / unit + gamma * P[0, 0])
    return -K


__all__ = ["contact_lqr_data", "contact_oracle_gain", "contact_transition", "discounted_lqr_gain_cross"]
