"""The sampled contact model and the contact mode's oracle (docs/theory.md §10): the averaged-force
transition of one sample (:func:`contact_transition`), the position-policy LQR data with its cross term
(:func:`contact_lqr_data`), the discounted LQR with a cross term (:func:`discounted_lqr_gain_cross`, reduced
to :func:`systems.qlearning.discounted_lqr_gain`) and the frozen-time oracle gain (:func:`contact_oracle_gain`).
"""
from __future__ import annotations

import numpy as np

from systems.qlearning.lqr import augmented_weights, discounted_lqr_gain, exosystem_matrices
from systems.validation import require_nonnegative, require_positive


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
    Q = augmented_weights(S, R, Ud)[0]                     # Sbar of eq. (13)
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


__all__ = ["contact_lqr_data", "contact_oracle_gain", "contact_transition", "discounted_lqr_gain_cross"]
