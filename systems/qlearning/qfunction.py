"""The quadratic Q-function ``Q(eta, u) = z' H z``, z = [eta; u] (eqs. 21-27), shared by the per-axis
learner (:mod:`systems.qlearning.learner`) and the contact-mode learner (:mod:`systems.contact_learning`):
its basis of unique monomials (erratum E3), the policy map C(L) of LSTD-Q, and the greedy policy of a Q matrix.
"""
from __future__ import annotations

import numpy as np

from systems.validation import require_int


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


class PolicyMap:
    """C(L): the basis of z = [eta; -L eta] as a linear map of the basis psi(eta).

    ``phi([eta; -L eta]) = C(L) psi(eta)``, C of shape (n_phi, n_psi); z = M eta with
    M = [I; -L], so the coefficient of eta_a eta_b in z_i z_j is M_ia M_jb + M_ib M_ja (a < b) or
    M_ia M_ja (a = b).
    """

    def __init__(self, phi_basis: QuadraticBasis, psi_basis: QuadraticBasis) -> None:
        q = psi_basis.p
        identity = np.zeros((phi_basis.p, q))        # [I; 0]: M of L = 0, copied by each call (read-only)
        identity[:q, :q] = np.eye(q)
        identity.setflags(write=False)
        self._identity = identity
        I, J = phi_basis.rows[:, None], phi_basis.cols[:, None]
        A, B = psi_basis.rows[None, :], psi_basis.cols[None, :]
        shape = (phi_basis.size, psi_basis.size)
        # flat indices of M_ia, M_jb, M_ib, M_ja, gathered in one fancy-indexing call
        self._index = np.stack([np.broadcast_to(I * q + A, shape), np.broadcast_to(J * q + B, shape),
                                np.broadcast_to(I * q + B, shape), np.broadcast_to(J * q + A, shape)])
        self._off = psi_basis.off_diagonal[None, :].astype(float)

    def matrix(self, L: np.ndarray) -> np.ndarray:
        """C(L) of shape (n_phi, n_psi) for the gain L of shape (dim eta,); a new array.

        M = [I; -L] is built per call: one map serves every context of a block (no scratch on self)."""
        M = self._identity.copy()
        M[-1, :] = L
        M[-1, :] *= -1.0
        v = M.reshape(-1)[self._index]
        v[2] *= v[3]
        v[2] *= self._off
        v[0] *= v[1]
        v[0] += v[2]
        return v[0]


def greedy_gain(H: np.ndarray, tolerance: float) -> np.ndarray | None:
    """Policy improvement eq. (27) on ``Q(eta, u) = z' H z``, z = [eta; u] (H of shape (p, p), one input):
    the minimiser ``u = -L eta``, ``L = H_uu^-1 H_u,eta`` (shape (p - 1,)), or None when the estimate is unusable.

    Accepted only if H_uu > 0, H is finite and the minimised Q-function
    ``eta' (H_ee - H_eu H_uu^-1 H_ue) eta`` (a cost-to-go, so >= 0) is positive semidefinite: its smallest
    eigenvalue >= ``-tolerance |trace|`` (round-off of a rank-deficient cost-to-go).
    """
    h_uu = H[-1, -1]
    if not (h_uu > 0.0 and np.all(np.isfinite(H))):
        return None
    greedy = H[-1, :-1] / h_uu
    value = H[:-1, :-1] - np.outer(H[:-1, -1], greedy)
    if np.linalg.eigvalsh(0.5 * (value + value.T))[0] < -tolerance * abs(np.trace(value)):
        return None
    return greedy


__all__ = ["PolicyMap", "QuadraticBasis", "greedy_gain"]
