"""Independent oracles for the tests: the optimal gains of the Cartesian loop and of contact mode,
built here from the physical parameters with SciPy's DARE (no production solver, no production
model builder: the tests compare the logged gains of a run with these).

- Cartesian loop (eq. 1, 13-14; docs/theory.md): x(k+1) = Ae x + Be fe with Ae = 1 - T Ke / Ce,
  Be = -T / Ce; state eta = [x; sigma], sigma(k+1) = Wd sigma; stage cost S (x - Ud sigma)^2 + R fe^2;
  discount gamma: the DARE of (sqrt(gamma) A, sqrt(gamma) B); fe = -L eta.
- Contact mode (docs/contact.md, "The oracle"): the tip moves linearly from x to a over the sample
  and the force is averaged over it, fe = -(Ce (a - x) / T + Ke (x + a) / 2) = fx x + fa a with
  fx = Ce / T - Ke / 2, fa = -(Ce / T + Ke / 2); input a (x(k+1) = a), the same exosystem and cost,
  so the stage cost has the cross term 2 eta' N a: Q = S s s' + R fx^2 e1 e1' (s = [1, -Ud]),
  N = R fx fa e1, R_a = R fa^2; scipy's ``solve_discrete_are(..., s=N)`` on the discounted system
  (the cross term is unchanged by the substitution z~ = gamma^(k/2) z, a~ = gamma^(k/2) a);
  a = K eta with K = -(R_a + B'PB)^-1 (B'PA + N') (the learner's sign).
"""
from __future__ import annotations

import numpy as np
import scipy.linalg

#: Relative tolerance of a gain logged in a run's CSV against these oracles (docs/decisions.md item 52):
#: the CSV keeps 10 significant digits (``.10g``: rounding <= 5e-10 relative) of the gains and of the
#: Ce, Ke the oracle is built from; measured 3.2e-10 (Cartesian LQR), 5.5e-10 (two-link contact) and
#: 9.1e-10 (Panda contact); 1e-8 leaves a factor of 10 for gains more sensitive to Ce, Ke.
LOGGED_GAIN_RTOL = 1e-8


def _exosystem(Wd, Ud) -> tuple[np.ndarray, np.ndarray]:
    Wd = np.atleast_2d(np.asarray(Wd, dtype=float))
    Ud = np.asarray(Ud, dtype=float).reshape(1, -1)
    return Wd, Ud


def _augmented(a: float, b: float, Wd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    m = Wd.shape[0]
    A = np.zeros((1 + m, 1 + m))
    A[0, 0] = a
    A[1:, 1:] = Wd
    B = np.zeros((1 + m, 1))
    B[0, 0] = b
    return A, B


def cartesian_lqr_gain(Ce: float, Ke: float, T: float, S: float, R: float, gamma: float, Wd=1.0, Ud=1.0
                       ) -> np.ndarray:
    """L (1 + m,) of fe = -L eta, the discounted LQR of the environment (eq. 1) and exosystem."""
    Wd, Ud = _exosystem(Wd, Ud)
    A, B = _augmented(1.0 - T * Ke / Ce, -T / Ce, Wd)
    s = np.hstack([np.ones((1, 1)), -Ud])
    Q, Rm = S * s.T @ s, np.array([[R]])
    As, Bs = np.sqrt(gamma) * A, np.sqrt(gamma) * B
    P = scipy.linalg.solve_discrete_are(As, Bs, Q, Rm)
    return np.linalg.solve(Rm + Bs.T @ P @ Bs, Bs.T @ P @ As).reshape(-1)


def contact_oracle_gain(Ce: float, Ke: float, T: float, S: float, R: float, gamma: float, Wd=1.0, Ud=1.0
                        ) -> np.ndarray:
    """K (1 + m,) of a* = K eta, the discounted LQR of the sampled contact with its cross term."""
    Wd, Ud = _exosystem(Wd, Ud)
    fx, fa = Ce / T - Ke / 2.0, -(Ce / T + Ke / 2.0)
    A, B = _augmented(0.0, 1.0, Wd)
    s = np.hstack([np.ones((1, 1)), -Ud])
    Q = S * s.T @ s
    Q[0, 0] += R * fx * fx
    N = np.zeros((A.shape[0], 1))
    N[0, 0] = R * fx * fa
    Ra = np.array([[R * fa * fa]])
    As, Bs = np.sqrt(gamma) * A, np.sqrt(gamma) * B
    P = scipy.linalg.solve_discrete_are(As, Bs, Q, Ra, s=N)
    return -np.linalg.solve(Ra + Bs.T @ P @ Bs, Bs.T @ P @ As + N.T).reshape(-1)
