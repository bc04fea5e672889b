"""Independent numpy re-check of a DOB certificate, test-side oracle (written from docs/theory.md §7
and §11 and docs/certificate.md, not from systems/): every matrix inequality rebuilt here with numpy
from the exported matrices (no production LMI builder is called), the region condition, positivity,
the budget, the bound.

``d`` is any object with the design's fields (a ``DobDesign`` / ``SectorDesign`` or :func:`from_json`
of the exported ``dob_design.json``). Vertex form: the unmatched input e (bound ``ebar``, weight
``mu_e``) enters as xi(k+1) += e, w~(k+1) -= K3 e; without it (``ebar`` = 0) its row and column are
absent. :func:`recheck_exported` re-checks an exported dict of either form completely and returns
the list of failed conditions (empty: certified).

Tolerances (the named constants below; tests/test_stated_tolerances.py checks that this paragraph
quotes their values): the LMIs and the budget are strict in the designs (eps I in scaled coordinates),
so the Jacobi-scaled minimum eigenvalues must be > 0 and the budget >= 0, with no allowance. The
exported bound is compared with sqrt(lambda_max(Cz P1^-1 Cz')) both ways at BOUND_RTOL = 1e-6
relative, the allowance of the library's own numpy check (``systems.lmi_certificate.BOUND_RTOL``,
one-sided there); what it has to cover is far smaller (measured: 4e-16 on the vertex designs,
roundings of P1^-1; 1.0e-9 on the sector designs, whose reported bound carries the factor 1 + 1e-9).
:func:`assert_certified` lets the recomputed bound exceed the design's by BOUND_ROUNDING = 1e-9
relative only (one-sided, roundings). V1 = K1 - G is compared at V1_RTOL = 1e-9 of max |K1| (one
subtraction in the recovery; measured 0).
"""
from __future__ import annotations

import itertools
import math
from types import SimpleNamespace

import numpy as np
import scipy.linalg

BOUND_RTOL = 1e-6       # exported bound vs sqrt(lambda_max(Cz P1^-1 Cz')), both ways (module docstring)
BOUND_ROUNDING = 1e-9   # assert_certified: recomputed bound <= the design's (1 + BOUND_ROUNDING)
V1_RTOL = 1e-9          # V1 = K1 - G: one subtraction in the recovery


def rho(matrix) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(matrix))))


def from_json(data: dict) -> SimpleNamespace:
    """The fields of an exported design as numpy arrays / floats."""
    fields = {key: np.asarray(value, dtype=float) if isinstance(value, list) else value for key, value in data.items()}
    for key in ("ebar", "mu_e", "rbar", "mu_r"):
        fields.setdefault(key, 0.0)
    return SimpleNamespace(**fields)


def weight(mu, r: int) -> np.ndarray:
    """mu I (a number: 2-norm bounds) or diag(mu) (a vector: per-joint bounds)."""
    return np.diag(np.broadcast_to(np.asarray(mu, dtype=float), (r,)).astype(float))


def supply(bound, mu) -> float:
    """wbar^2 mu_w, or sum_i wbar_i^2 mu_w,i for per-joint bounds."""
    return float(np.sum(np.asarray(bound, dtype=float) ** 2 * np.asarray(mu, dtype=float)))


def w_reach(C: np.ndarray, bound) -> np.ndarray:
    """max |(C w)_i| over |w|_2 <= bound (a number) or over |w_j| <= bound_j (a vector)."""
    if np.ndim(bound) == 0:
        return float(bound) * np.linalg.norm(C, axis=1)
    return np.abs(C) @ np.asarray(bound, dtype=float)


def unmatched_directions(Gamma: np.ndarray) -> np.ndarray:
    """An orthonormal basis of the complement of range(Gamma) (SciPy's null space of Gamma')."""
    return scipy.linalg.null_space(np.asarray(Gamma, dtype=float).T)


def independent_check(d) -> dict:
    Phi, Gamma, Wf, Uf = (np.asarray(a) for a in (d.Phi, d.Gamma, d.Wf, d.Uf))
    K1, K2, K3, V1, V2 = (np.asarray(a) for a in (d.K1, d.K2, d.K3, d.V1, d.V2))
    P1, P2 = np.asarray(d.P1), np.asarray(d.P2)
    N, n = Gamma.shape
    r = Uf.shape[1]
    Q1 = np.linalg.inv(P1)
    X1, X2, X3 = K1 @ Q1, V1 @ Q1, P2 @ K3
    Aw = P2 @ Wf + X3 @ Uf
    lam, mu_w, mu_d = d.lam, d.mu_w, d.mu_d
    ebar, mu_e = float(getattr(d, "ebar", 0.0)), float(getattr(d, "mu_e", 0.0))
    rbar, mu_r = float(getattr(d, "rbar", 0.0)), float(getattr(d, "mu_r", 0.0))
    ne = N if ebar > 0 else 0           # size of the unmatched input block
    Pi = unmatched_directions(Gamma) if rbar > 0 else np.zeros((N, 0))
    nr = Pi.shape[1]                    # the reference's unmatched part r = Pi rho enters xi only
    Z = np.zeros
    out = {"lmi_min": [], "vertex_rho": [], "n_vertices": 0}
    for bits in itertools.product((0.0, 1.0), repeat=n):
        Dl = np.diag(bits)
        Dm = np.eye(n) - Dl
        A1 = Phi @ Q1 + Gamma @ Dl @ X1 + Gamma @ Dm @ X2
        Y2 = Gamma @ (Dl @ K2 + Dm @ V2) @ Uf
        Y3 = Y2 + Uf
        # signals: xi, w~, w, delta, e, rho | rows xi(k+1) (Q1 coordinates), w~(k+1) (times P2)
        big = np.block([
            [lam * Q1, Z((N, r)), Z((N, r)), Z((N, r)), Z((N, ne)), Z((N, nr)), A1.T, Z((N, r))],
            [Z((r, N)), lam * P2, Z((r, r)), Z((r, r)), Z((r, ne)), Z((r, nr)), Y2.T, Aw.T],
            [Z((r, N)), Z((r, r)), weight(mu_w, r), Z((r, r)), Z((r, ne)), Z((r, nr)), Y3.T, Z((r, r))],
            [Z((r, N)), Z((r, r)), Z((r, r)), weight(mu_d, r), Z((r, ne)), Z((r, nr)), Z((r, N)), -P2],
            [Z((ne, N)), Z((ne, r)), Z((ne, r)), Z((ne, r)), mu_e * np.eye(ne), Z((ne, nr)), np.eye(N)[:ne],
             -(P2 @ K3)[:, :ne].T],
            [Z((nr, N)), Z((nr, r)), Z((nr, r)), Z((nr, r)), Z((nr, ne)), mu_r * np.eye(nr), Pi.T, Z((nr, r))],
            [A1, Y2, Y3, Z((N, r)), np.eye(N)[:, :ne], Pi, Q1, Z((N, r))],
            [Z((r, N)), Aw, Z((r, r)), -P2, -(P2 @ K3)[:, :ne], Z((r, nr)), Z((r, N)), P2],
        ])
        assert np.allclose(big, big.T, atol=1e-9 * np.abs(big).max())
        out["lmi_min"].append(jacobi_min_eig(big))    # congruence with a positive diagonal
        out["vertex_rho"].append(rho(Phi + Gamma @ (Dl @ K1 + Dm @ V1)))
        out["n_vertices"] += 1
    out["observer_rho"] = rho(Wf + K3 @ Uf)
    out["budget"] = 1.0 - lam - supply(d.wbar, mu_w) - supply(d.dbar, mu_d) - ebar**2 * mu_e - rbar**2 * mu_r
    V2Uf = V2 @ Uf
    reach = w_reach(V2Uf, d.wbar)
    out["linear_margin"] = [
        float(d.tau_max[i] - reach[i]
              - math.sqrt(max(0.0, V1[i] @ Q1 @ V1[i] + V2Uf[i] @ np.linalg.inv(P2) @ V2Uf[i])))
        for i in range(n)
    ]
    out["bound"] = math.sqrt(np.linalg.eigvalsh(d.Cz @ Q1 @ d.Cz.T).max())
    out["lam_in_01"] = 0.0 < lam < 1.0
    out["P_positive"] = np.linalg.eigvalsh(P1).min() > 0 and np.linalg.eigvalsh(P2).min() > 0
    return out


def assert_certified(d):
    c = independent_check(d)
    assert c["n_vertices"] == 2 ** d.Gamma.shape[1]
    assert c["lam_in_01"] and c["P_positive"] and np.min(d.mu_w) > 0 and np.min(d.mu_d) > 0
    assert min(c["lmi_min"]) > 0, c["lmi_min"]
    assert max(c["vertex_rho"]) < 1 and c["observer_rho"] < 1
    assert c["budget"] >= 0.0     # imposed strictly (eps), no allowance
    assert min(c["linear_margin"]) > 0
    assert c["bound"] <= d.bound * (1 + BOUND_ROUNDING)
    return c


# ---------------------------------------------------------------------------------------------
# complete re-check of an exported certificate (vertex or sector)
# ---------------------------------------------------------------------------------------------


def jacobi_min_eig(matrix: np.ndarray) -> float:
    """min eigenvalue of D^-1/2 M D^-1/2, D = diag(M) (congruence with a positive diagonal keeps the
    sign of the eigenvalues; -inf when a diagonal entry is not positive)."""
    matrix = 0.5 * (matrix + matrix.T)
    diagonal = np.diag(matrix)
    if np.any(diagonal <= 0):
        return -math.inf
    scale = 1.0 / np.sqrt(diagonal)
    return float(np.linalg.eigvalsh(matrix * scale[:, None] * scale[None, :]).min())


def sector_check(d) -> dict:
    """The sector certificate of docs/theory.md §11 rebuilt with numpy: with z = [xi; w~; w; delta; psi],
    M = [[Phi + Gamma K1, Y2, Y2 + Uf, 0, -Gamma], [0, Wf + K3 Uf, 0, -I, 0]], Y2 = Gamma K2 Uf,
    W = blkdiag(lam P1, lam P2, mu_w I, mu_d I, 2 S), W(psi, xi) = -S G; W - M' blkdiag(P1, P2) M > 0."""
    Phi, Gamma, Wf, Uf = (np.asarray(a, dtype=float) for a in (d.Phi, d.Gamma, d.Wf, d.Uf))
    K1, K2, K3, G = (np.asarray(a, dtype=float) for a in (d.K1, d.K2, d.K3, d.G))
    P1, P2 = np.asarray(d.P1, dtype=float), np.asarray(d.P2, dtype=float)
    S = np.asarray(d.Ssec, dtype=float)       # the design's (n,) diagonal, or the exported diag matrix
    S = np.diag(S) if S.ndim == 1 else S
    N, n = Gamma.shape
    r = Uf.shape[1]
    Z = np.zeros
    Y2 = Gamma @ K2 @ Uf
    M = np.block([[Phi + Gamma @ K1, Y2, Y2 + Uf, Z((N, r)), -Gamma],
                  [Z((r, N)), Wf + K3 @ Uf, Z((r, r)), -np.eye(r), Z((r, n))]])
    W = np.block([
        [d.lam * P1, Z((N, r)), Z((N, r)), Z((N, r)), -(S @ G).T],
        [Z((r, N)), d.lam * P2, Z((r, r)), Z((r, r)), Z((r, n))],
        [Z((r, N)), Z((r, r)), weight(d.mu_w, r), Z((r, r)), Z((r, n))],
        [Z((r, N)), Z((r, r)), Z((r, r)), weight(d.mu_d, r), Z((r, n))],
        [-(S @ G), Z((n, r)), Z((n, r)), Z((n, r)), 2.0 * S],
    ])
    Pbar = np.block([[P1, Z((N, r))], [Z((r, N)), P2]])
    Q1 = np.linalg.inv(P1)
    c = K2 @ Uf
    V1 = K1 - G
    reach = w_reach(c, d.wbar)
    return {
        "lmi_min": jacobi_min_eig(W - M.T @ Pbar @ M),
        "closed_rho": rho(Phi + Gamma @ K1),
        "observer_rho": rho(Wf + K3 @ Uf),
        "budget": 1.0 - d.lam - supply(d.wbar, d.mu_w) - supply(d.dbar, d.mu_d),
        "linear_margin": [float(d.tau_max[i] - reach[i]
                                - math.sqrt(V1[i] @ Q1 @ V1[i] + c[i] @ np.linalg.inv(P2) @ c[i])) for i in range(n)],
        "bound": math.sqrt(np.linalg.eigvalsh(d.Cz @ Q1 @ np.asarray(d.Cz).T).max()),
        "min_S": float(np.min(np.diag(S))) if np.count_nonzero(S - np.diag(np.diag(S))) == 0 else -math.inf,
        "V1_error": float(np.abs(np.asarray(d.V1) - V1).max() / max(1.0, np.abs(K1).max())),
    }


def _common_failures(d, c: dict) -> list[str]:
    failures = []
    if not 0.0 < d.lam < 1.0:
        failures.append(f"lam = {d.lam} not in (0, 1)")
    for name in ("P1", "P2"):
        if not np.linalg.eigvalsh(0.5 * (np.asarray(getattr(d, name)) + np.asarray(getattr(d, name)).T)).min() > 0:
            failures.append(f"{name} not positive definite")
    if not (np.min(d.mu_w) > 0 and np.min(d.mu_d) > 0):
        failures.append(f"mu_w = {d.mu_w}, mu_d = {d.mu_d} not positive")
    if np.ndim(d.wbar) != np.ndim(d.dbar) or np.ndim(d.mu_w) != np.ndim(d.wbar) or np.ndim(d.mu_d) != np.ndim(d.dbar):
        failures.append("wbar, dbar, mu_w, mu_d not all numbers (2-norm bounds) or all vectors (per joint)")
    if not c["budget"] >= 0.0:     # the designs impose it strictly (eps), no allowance
        failures.append(f"budget violated by {-c['budget']:.3e}")
    if not min(c["linear_margin"]) > 0:
        failures.append(f"region: reachable torque exceeds tau_max (margins {c['linear_margin']})")
    if not c["observer_rho"] < 1:
        failures.append(f"observer spectral radius {c['observer_rho']:.4f} >= 1")
    if not abs(d.bound - c["bound"]) <= BOUND_RTOL * c["bound"]:     # P1^-1 vs the design's Q1: roundings only
        failures.append(f"bound: exported {d.bound:.6g}, recomputed {c['bound']:.6g}")
    return failures


def recheck_exported(data: dict) -> list[str]:
    """Every condition of an exported certificate (``dob_design.json`` of either form), re-checked
    from the dict alone; returns the failures (empty list: certified)."""
    d = from_json(data)
    if data.get("certificate", "vertex") == "sector":
        c = sector_check(d)
        failures = _common_failures(d, c)
        if not c["lmi_min"] > 0:
            failures.append(f"sector LMI W - M' Pbar M min eigenvalue {c['lmi_min']:.3e}")
        if not c["min_S"] > 0:
            failures.append(f"sector multiplier S not positive (min {c['min_S']:.3e})")
        if not c["V1_error"] <= V1_RTOL:
            failures.append(f"V1 != K1 - G (relative error {c['V1_error']:.3e})")
        if not c["closed_rho"] < 1:
            failures.append(f"Phi + Gamma K1 spectral radius {c['closed_rho']:.4f} >= 1")
        return failures
    c = independent_check(d)
    failures = _common_failures(d, c)
    if c["n_vertices"] != 2 ** np.asarray(d.Gamma).shape[1]:
        failures.append(f"{c['n_vertices']} vertices checked")
    if not min(c["lmi_min"]) > 0:
        failures.append(f"vertex LMI min eigenvalues {c['lmi_min']}")
    if not max(c["vertex_rho"]) < 1:
        failures.append(f"vertex closed loop spectral radius {max(c['vertex_rho']):.4f} >= 1")
    return failures
