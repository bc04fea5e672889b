"""Independent numpy re-check of a DOB certificate (written from docs/theory.md §7, not from
systems/lmi.py): every vertex LMI's eigenvalues, the budget, the linear-region margins, the bound.

``d`` is any object with the design's fields (a ``DobDesign`` or :func:`from_json` of the exported
``dob_design.json``). The unmatched input e (bound ``ebar``, weight ``mu_e``) enters as
xi(k+1) += e, w~(k+1) -= K3 e; without it (``ebar`` = 0) its row and column are absent.
"""
from __future__ import annotations

import itertools
import math
from types import SimpleNamespace

import numpy as np


def rho(matrix) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(matrix))))


def from_json(data: dict) -> SimpleNamespace:
    """The fields of an exported design as numpy arrays / floats."""
    fields = {key: np.asarray(value, dtype=float) if isinstance(value, list) else value for key, value in data.items()}
    fields.setdefault("ebar", 0.0)
    fields.setdefault("mu_e", 0.0)
    return SimpleNamespace(**fields)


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
    ne = N if ebar > 0 else 0           # size of the unmatched input block
    Z = np.zeros
    out = {"lmi_min": [], "vertex_rho": [], "n_vertices": 0}
    for bits in itertools.product((0.0, 1.0), repeat=n):
        Dl = np.diag(bits)
        Dm = np.eye(n) - Dl
        A1 = Phi @ Q1 + Gamma @ Dl @ X1 + Gamma @ Dm @ X2
        Y2 = Gamma @ (Dl @ K2 + Dm @ V2) @ Uf
        Y3 = Y2 + Uf
        # signals: xi, w~, w, delta, e | rows xi(k+1) (Q1 coordinates), w~(k+1) (times P2)
        big = np.block([
            [lam * Q1, Z((N, r)), Z((N, r)), Z((N, r)), Z((N, ne)), A1.T, Z((N, r))],
            [Z((r, N)), lam * P2, Z((r, r)), Z((r, r)), Z((r, ne)), Y2.T, Aw.T],
            [Z((r, N)), Z((r, r)), mu_w * np.eye(r), Z((r, r)), Z((r, ne)), Y3.T, Z((r, r))],
            [Z((r, N)), Z((r, r)), Z((r, r)), mu_d * np.eye(r), Z((r, ne)), Z((r, N)), -P2],
            [Z((ne, N)), Z((ne, r)), Z((ne, r)), Z((ne, r)), mu_e * np.eye(ne), np.eye(N)[:ne], -(P2 @ K3)[:, :ne].T],
            [A1, Y2, Y3, Z((N, r)), np.eye(N)[:, :ne], Q1, Z((N, r))],
            [Z((r, N)), Aw, Z((r, r)), -P2, -(P2 @ K3)[:, :ne], Z((r, N)), P2],
        ])
        assert np.allclose(big, big.T, atol=1e-9 * np.abs(big).max())
        scale = 1.0 / np.sqrt(np.diag(big))          # congruence with a positive diagonal
        out["lmi_min"].append(float(np.linalg.eigvalsh(big * scale[:, None] * scale[None, :]).min()))
        out["vertex_rho"].append(rho(Phi + Gamma @ (Dl @ K1 + Dm @ V1)))
        out["n_vertices"] += 1
    out["observer_rho"] = rho(Wf + K3 @ Uf)
    out["budget"] = 1.0 - lam - d.wbar**2 * mu_w - d.dbar**2 * mu_d - ebar**2 * mu_e
    V2Uf = V2 @ Uf
    out["linear_margin"] = [
        float(d.tau_max[i] - d.wbar * np.linalg.norm(V2Uf[i])
              - math.sqrt(V1[i] @ Q1 @ V1[i] + V2Uf[i] @ np.linalg.inv(P2) @ V2Uf[i]))
        for i in range(n)
    ]
    out["bound"] = math.sqrt(np.linalg.eigvalsh(d.Cz @ Q1 @ d.Cz.T).max())
    out["lam_in_01"] = 0.0 < lam < 1.0
    out["P_positive"] = np.linalg.eigvalsh(P1).min() > 0 and np.linalg.eigvalsh(P2).min() > 0
    return out


def assert_certified(d):
    c = independent_check(d)
    assert c["n_vertices"] == 2 ** d.Gamma.shape[1]
    assert c["lam_in_01"] and c["P_positive"] and d.mu_w > 0 and d.mu_d > 0
    assert min(c["lmi_min"]) > 0, c["lmi_min"]
    assert max(c["vertex_rho"]) < 1 and c["observer_rho"] < 1
    assert c["budget"] >= -1e-12
    assert min(c["linear_margin"]) > 0
    assert c["bound"] <= d.bound * (1 + 1e-9)
    return c
