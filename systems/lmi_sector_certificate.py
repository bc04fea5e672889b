"""The sector-form certificate of the bounded DOB design and its numpy re-check (docs/theory.md §11,
docs/certificate.md); plain numpy, no solver. The synthesis is ``systems.lmi_sector``, which
re-exports the names here.

With ``z = [xi; w~; w; delta; (e); (rho); psi]``, ``Y2 = Gamma K2 Uf``, ``Y3 = Y2 + Uf``,
``Aw = Wf + K3 Uf`` and the unmatched inputs of :func:`systems.lmi_certificate.unmatched_inputs` (the
plant's e: ``xi += e``, ``w~ -= K3 e``, weight ``mu_e I``, when ``ebar > 0``; the reference's
``r = Pi rho``: ``xi += Pi rho`` only, weight ``mu_r I``, when ``rbar > 0``; the vertex form's own)::

    M = [[Phi + Gamma K1, Y2, Y3, 0,  I,   Pi, -Gamma],
         [0,              Aw, 0,  -I, -K3, 0,  0     ]]
    W = blkdiag(lam P1, lam P2, mu_w I, mu_d I, mu_e I, mu_r I, 2 S),  W(psi, xi) = -S G
    certificate:  W - M' blkdiag(P1, P2) M >= 0,
                  wbar^2 mu_w + dbar^2 mu_d + ebar^2 mu_e + rbar^2 mu_r <= 1 - lam

(per-joint bounds: ``diag(mu_w)``, ``diag(mu_d)`` and the budget of ``systems.lmi_bounds``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from systems.dob import DobGains
from systems.linalg import spectral_radius
from systems.lmi_bounds import budget_use, reach as bound_reach, weight
from systems.lmi_certificate import (BOUND_RTOL, BoundForms, BUDGET_ATOL, CertificateError, DobDesign, bound_fields,
                                     performance_bound, unmatched_budget, unmatched_inputs)
from systems.lmi_program import block, block_diag, sym

__all__ = ["SectorDesign", "SectorCertificate", "sector_lmi_matrix"]


def _scaled_min_eig(matrix: np.ndarray) -> float:
    """Min eigenvalue of ``D^-1/2 X D^-1/2`` with ``D = diag(X)`` (scale-free positivity test)."""
    d = np.sqrt(np.maximum(np.abs(np.diag(matrix)), 1e-300))
    return float(np.linalg.eigvalsh(sym(matrix / np.outer(d, d)))[0])


def sector_lmi_matrix(Phi, Gamma, Wf, Uf, K1, K2, K3, G, S, P1, P2, lam, mu_w, mu_d, ebar: float = 0.0,
                      mu_e: float = 0.0, rbar: float = 0.0, mu_r: float = 0.0) -> np.ndarray:
    """``W - M' blkdiag(P1, P2) M`` of the sector certificate (module docstring), original units;
    ``S`` is the diagonal (vector); ``mu_w``, ``mu_d`` numbers (scalar bounds) or vectors (per-joint
    bounds, ``diag(mu)``); the rows and columns of e (``ebar > 0``) and of r (``rbar > 0``) with their
    weights ``mu_e``, ``mu_r``. Positive semidefinite iff the dissipation inequality holds."""
    N, m = Gamma.shape
    r = Uf.shape[1]
    Y2 = Gamma @ K2 @ Uf
    extra = unmatched_inputs(Gamma, K3, ebar, mu_e, rbar, mu_r)
    M = block([[Phi + Gamma @ K1, Y2, Y2 + Uf, np.zeros((N, r))] + [xi for _, xi, _ in extra] + [-Gamma],
               [np.zeros((r, N)), Wf + K3 @ Uf, np.zeros((r, r)), -np.eye(r)] + [wt for _, _, wt in extra]
               + [np.zeros((r, m))]])
    S = np.diag(np.asarray(S, dtype=float))
    W = block_diag(lam * P1, lam * P2, weight(mu_w, r), weight(mu_d, r), *[w for w, _, _ in extra], 2.0 * S)
    W[-m:, :N] = -S @ G
    W[:N, -m:] = -(S @ G).T
    return sym(W - M.T @ block_diag(P1, P2) @ M)


@dataclass(frozen=True)
class SectorCertificate:
    """Numpy re-check of a sector design (original units): ``lmi_min_eigenvalue`` of the
    Jacobi-scaled ``W - M' Pbar M`` (> 0), ``budget_margin`` = 1 - lam - wbar^2 mu_w - dbar^2 mu_d
    - ebar^2 mu_e - rbar^2 mu_r (>= 0), ``linear_region_margins`` tau_i - max |(v - G xi)_i| over E and
    |w| <= wbar (> 0), the
    spectral radii of the unsaturated loop ``Phi + Gamma K1`` and of the observer (< 1), the bound."""

    lmi_min_eigenvalue: float
    budget_margin: float
    linear_region_margins: tuple
    closed_loop_spectral_radius: float
    observer_spectral_radius: float
    min_S: float
    bound_recomputed: float
    passed: bool = True


@dataclass(frozen=True, eq=False)
class SectorDesign(BoundForms, DobGains):
    """Gains of the bounded DOB with a sector certificate; the attributes ``DobController.from_design``
    reads (K1, K2, K3, Wf, Uf, tau_max) plus everything needed to re-check it. ``V1 = K1 - G``;
    ``ebar``, ``rbar`` (0: not modelled) bound the unmatched inputs e and r of the module docstring."""

    Q1: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    G: np.ndarray
    Ssec: np.ndarray          # (n,) diagonal of the sector multiplier S
    lam: float
    mu_w: float | np.ndarray      # a number (scalar bounds) or the diagonal of diag(mu_w) (per-joint bounds)
    mu_d: float | np.ndarray
    wbar: float | np.ndarray      # a bound on |w|_2, or one per component (systems.lmi_bounds)
    dbar: float | np.ndarray
    tau_max: np.ndarray
    Cz: np.ndarray
    bound: float
    solver: str
    solve_time_s: float
    n_solves: int
    lam_history: tuple = ()
    certificate_form: str = "sector"
    ebar: float = 0.0             # bound on |e|, the plant's unmatched part of F (0: not modelled)
    mu_e: float = 0.0
    rbar: float = 0.0             # bound on |r|, the reference's unmatched part (0: not modelled)
    mu_r: float = 0.0

    def check(self) -> tuple[SectorCertificate, list[str]]:
        """Every condition recomputed with numpy; the certificate and the list of failures."""
        failures = []
        L = sector_lmi_matrix(self.Phi, self.Gamma, self.Wf, self.Uf, self.K1, self.K2, self.K3, self.G,
                              self.Ssec, self.P1, self.P2, self.lam, self.mu_w, self.mu_d, self.ebar, self.mu_e,
                              self.rbar, self.mu_r)
        lmi_min = _scaled_min_eig(L)
        if not lmi_min > 0:
            failures.append(f"sector LMI W - M' Pbar M not positive definite (min scaled eigenvalue {lmi_min:.3e})")
        positive = [float(np.linalg.eigvalsh(sym(self.P1))[0]), float(np.linalg.eigvalsh(sym(self.P2))[0]),
                    float(np.min(self.Ssec)), float(np.min(self.mu_w)), float(np.min(self.mu_d))]
        positive += [mu for bound, mu in ((self.ebar, self.mu_e), (self.rbar, self.mu_r)) if bound > 0.0]
        if not (min(positive) > 0 and 0 < self.lam < 1):
            failures.append(f"P1, P2, S, mu_w, mu_d (mu_e, mu_r with their inputs) must be positive and 0 < lam < 1, got min eig P1 "
                            f"{positive[0]:.3e}, P2 {positive[1]:.3e}, min S {positive[2]:.3e}, mu {positive[3:]}, "
                            f"lam {self.lam}")
        budget = (1.0 - self.lam - budget_use(self.wbar, self.mu_w) - budget_use(self.dbar, self.mu_d)
                  - unmatched_budget(self))
        if budget < -BUDGET_ATOL:
            failures.append(f"budget wbar^2 mu_w + dbar^2 mu_d + ebar^2 mu_e + rbar^2 mu_r <= 1 - lam violated by "
                            f"{-budget:.3e}")
        c = self.K2 @ self.Uf
        Q1 = np.linalg.inv(self.P1)
        P2_inv = np.linalg.inv(self.P2)
        V1 = self.K1 - self.G
        w_reach = bound_reach(c, self.wbar)
        margins = []
        for i in range(self.Gamma.shape[1]):
            reach = math.sqrt(max(0.0, float(V1[i] @ Q1 @ V1[i] + c[i] @ P2_inv @ c[i]))) + float(w_reach[i])
            margins.append(float(self.tau_max[i] - reach))
            if not margins[-1] > 0:
                failures.append(f"region of joint {i}: |(v - G xi)_{i}| can reach {reach:.4g} > tau_max {self.tau_max[i]:g}")
        closed = spectral_radius(self.Phi + self.Gamma @ self.K1)
        observer = spectral_radius(self.Wf + self.K3 @ self.Uf)
        if not (closed < 1 and observer < 1):
            failures.append(f"spectral radius of Phi + Gamma K1 {closed:.5f}, of Wf + K3 Uf {observer:.5f} (must be < 1)")
        bound = performance_bound(self.Cz, Q1)
        if bound > self.bound * (1 + BOUND_RTOL) + 1e-12:
            failures.append(f"bound recomputed {bound:.6g} exceeds the reported {self.bound:.6g}")
        certificate = SectorCertificate(lmi_min, float(budget), tuple(margins), closed, observer,
                                        float(np.min(self.Ssec)), bound, not failures)
        return certificate, failures

    def verify(self) -> SectorCertificate:
        """The numpy re-check; raises ``systems.lmi.CertificateError`` naming what failed."""
        certificate, failures = self.check()
        if failures:
            raise CertificateError("sector DOB certificate failed: " + "; ".join(failures))
        return certificate

    def as_vertex_design(self) -> DobDesign:
        """The same gains and Lyapunov data as a vertex-form ``DobDesign`` (``V1 = K1 - G``); its
        ``verify()`` checks all 2^n vertex LMIs of docs/theory.md §7 (practical for small n)."""
        return DobDesign(K1=self.K1, K2=self.K2, K3=self.K3, V1=self.V1, V2=self.V2, Wf=self.Wf, Uf=self.Uf,
                         Phi=self.Phi, Gamma=self.Gamma, Q1=self.Q1, P1=self.P1, P2=self.P2, lam=self.lam,
                         mu_w=self.mu_w, mu_d=self.mu_d, wbar=self.wbar, dbar=self.dbar, tau_max=self.tau_max,
                         Cz=self.Cz, bound=self.bound, solver=self.solver, solve_time_s=self.solve_time_s,
                         n_solves=self.n_solves, ebar=self.ebar, mu_e=self.mu_e, rbar=self.rbar, mu_r=self.mu_r)

    def to_json_dict(self) -> dict:
        def lst(a):
            return np.asarray(a, dtype=float).tolist()

        keys = ("Phi", "Gamma", "Wf", "Uf", "K1", "K2", "K3", "V1", "V2", "P1", "P2", "G", "tau_max", "Cz")
        return {"certificate": "sector", **{k: lst(getattr(self, k)) for k in keys},
                "Ssec": lst(np.diag(self.Ssec)), "lam": self.lam, "bound_form": self.bound_form, **bound_fields(self),
                **{name: float(getattr(self, name)) for name in ("ebar", "mu_e", "rbar", "mu_r")},
                "bound": self.bound, "bound_per_joint": lst(self.bound_per_joint), "solver": self.solver,
                "solve_time_s": self.solve_time_s, "n_solves": self.n_solves,
                "ellipsoid": "xi' P1 xi + w~' P2 w~ <= 1",
                "inequality": "W - M' blkdiag(P1, P2) M >= 0 with W(psi, xi) = -Ssec G (docs/theory.md §11)"}
