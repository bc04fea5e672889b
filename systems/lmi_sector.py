"""Sector-form LMI design of the bounded DOB gains: one LMI for any n (docs/theory.md §11).

The vertex form (docs/theory.md §7, ``systems.lmi``) needs one LMI per saturation vertex, 2^n of
them (128 for a 7-joint arm, each ~56 x 56; one solve takes minutes). The generalised sector
condition for the dead-zone (Tarbouriech, Garcia, Gomes da Silva Jr., Queinnec, *Stability and
Stabilization of Linear Systems with Saturating Actuators*, Springer 2011, Lemma 1.6) needs one.

Loop: ``u = sat(v) = v - psi``, ``psi = dz(v)``, ``v = K1 xi + K2 Uf (w + w~)``. Sector condition
(hypothesis checked on the region below): if ``|(v - G xi)_i| <= tau_i`` for all i then
``psi' S (psi - G xi) <= 0`` for every diagonal ``S > 0``. With ``z = [xi; w~; w; delta; psi]``,
``Y2 = Gamma K2 Uf``, ``Y3 = Y2 + Uf``, ``Aw = Wf + K3 Uf``::

    M = [[Phi + Gamma K1, Y2, Y3, 0, -Gamma],
         [0,              Aw, 0,  -I, 0     ]]
    W = blkdiag(lam P1, lam P2, mu_w I, mu_d I, 2 S),  W(psi, xi) = -S G,  W(xi, psi) = -G' S
    certificate:  W - M' blkdiag(P1, P2) M >= 0,       wbar^2 mu_w + dbar^2 mu_d <= 1 - lam
    region:       sqrt((K1 - G)_i Q1 (K1 - G)_i' + (K2 Uf)_i P2^-1 (K2 Uf)_i') + wbar |(K2 Uf)_i| <= tau_i

Per-joint bounds (``wbar``, ``dbar`` vectors, ``|w_i| <= wbar_i``, ``|delta_i| <= dbar_i``,
``systems.lmi_bounds``): ``diag(mu_w)``, ``diag(mu_d)`` instead of ``mu_w I``, ``mu_d I``, the budget
``sum_i wbar_i^2 mu_w,i + sum_i dbar_i^2 mu_d,i <= 1 - lam`` and ``sum_j |(K2 Uf)_ij| wbar_j`` instead
of ``wbar |(K2 Uf)_i|`` in the region.

With ``V = xi' P1 xi + w~' P2 w~`` this gives ``V(k+1) <= lam V(k) + mu_w |w|^2 + mu_d |delta|^2
<= 1`` on ``E = {V <= 1}``: ``E`` is invariant, and ``|Cz xi| <= sqrt(lambda_max(Cz Q1 Cz'))``
(``Q1 = P1^-1``). Synthesis by the congruence ``diag(Q1, I, I, I, S^-1)`` with ``Y = K1 Q1``,
``X2 = (K1 - G) Q1``, ``U = S^-1`` (linear at fixed ``lam``; ``K2``, ``K3`` fixed beforehand), and
the selection rule of docs/theory.md §7 (value-based scaling, parabolic ``lam`` rule, minimum of a
strictly convex norm at ``gz <= (1 + select_slack) gz*``). Every design is re-checked with numpy in original units
(:meth:`SectorDesign.verify`); an uncertified design raises.

With ``V1 = K1 - G`` (exported), the sector certificate is also a vertex certificate of §7:
``psi = (I - D) G xi`` zeroes the sector term at every vertex D (:meth:`SectorDesign.as_vertex_design`).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from systems.dob import DobGains
from systems.linalg import spectral_radius
from systems.lmi_bounds import as_bound, budget_use, describe, form_of, reach as bound_reach, weight
from systems.lmi_certificate import (BOUND_RTOL, BoundForms, BUDGET_ATOL, CertificateError, DobDesign, LmiInfeasibleError,
                                     bound_fields, joint_bounds, performance_bound)
from systems.lmi_program import Layout, block, block_diag, lmi_program, refined_lam, selection_weights, sym, transpose
from systems.lmi_solve import noting_solver, solve_accurately

REFERENCE_EPS = 1e-9   # strictness of the first solve, in unscaled coordinates (Q1 ~ bound^2)
U_MIN = 1e-3   # lower bound of the scaled sector multiplier U = S^-1 (the optimum drives U to it; docs/theory.md §11)
U_REFERENCE = 1.0   # the selection draws the scaled sector multiplier U = S^-1 to U_REFERENCE I

__all__ = ["SectorDesign", "SectorCertificate", "design_dob_gains_sector", "sector_lmi_matrix"]


def _scaled_min_eig(matrix: np.ndarray) -> float:
    """Min eigenvalue of ``D^-1/2 X D^-1/2`` with ``D = diag(X)`` (scale-free positivity test)."""
    d = np.sqrt(np.maximum(np.abs(np.diag(matrix)), 1e-300))
    return float(np.linalg.eigvalsh(sym(matrix / np.outer(d, d)))[0])


def sector_lmi_matrix(Phi, Gamma, Wf, Uf, K1, K2, K3, G, S, P1, P2, lam, mu_w, mu_d) -> np.ndarray:
    """``W - M' blkdiag(P1, P2) M`` of the sector certificate (module docstring), original units;
    ``S`` is the diagonal (vector); ``mu_w``, ``mu_d`` numbers (scalar bounds) or vectors (per-joint
    bounds, ``diag(mu)``). Positive semidefinite iff the dissipation inequality holds."""
    N, m = Gamma.shape
    r = Uf.shape[1]
    Y2 = Gamma @ K2 @ Uf
    M = block([[Phi + Gamma @ K1, Y2, Y2 + Uf, np.zeros((N, r)), -Gamma],
               [np.zeros((r, N)), Wf + K3 @ Uf, np.zeros((r, r)), -np.eye(r), np.zeros((r, m))]])
    S = np.diag(np.asarray(S, dtype=float))
    W = block_diag(lam * P1, lam * P2, weight(mu_w, r), weight(mu_d, r), 2.0 * S)
    W[-m:, :N] = -S @ G
    W[:N, -m:] = -(S @ G).T
    return sym(W - M.T @ block_diag(P1, P2) @ M)


@dataclass(frozen=True)
class SectorCertificate:
    """Numpy re-check of a sector design (original units): ``lmi_min_eigenvalue`` of the
    Jacobi-scaled ``W - M' Pbar M`` (> 0), ``budget_margin`` = 1 - lam - wbar^2 mu_w - dbar^2 mu_d
    (>= 0), ``linear_region_margins`` tau_i - max |(v - G xi)_i| over E and |w| <= wbar (> 0), the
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
    reads (K1, K2, K3, Wf, Uf, tau_max) plus everything needed to re-check it. ``V1 = K1 - G``."""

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

    def check(self) -> tuple[SectorCertificate, list[str]]:
        """Every condition recomputed with numpy; the certificate and the list of failures."""
        failures = []
        L = sector_lmi_matrix(self.Phi, self.Gamma, self.Wf, self.Uf, self.K1, self.K2, self.K3, self.G,
                              self.Ssec, self.P1, self.P2, self.lam, self.mu_w, self.mu_d)
        lmi_min = _scaled_min_eig(L)
        if not lmi_min > 0:
            failures.append(f"sector LMI W - M' Pbar M not positive definite (min scaled eigenvalue {lmi_min:.3e})")
        positive = [float(np.linalg.eigvalsh(sym(self.P1))[0]), float(np.linalg.eigvalsh(sym(self.P2))[0]),
                    float(np.min(self.Ssec)), float(np.min(self.mu_w)), float(np.min(self.mu_d))]
        if not (min(positive) > 0 and 0 < self.lam < 1):
            failures.append(f"P1, P2, S, mu_w, mu_d must be positive and 0 < lam < 1, got min eig P1 "
                            f"{positive[0]:.3e}, P2 {positive[1]:.3e}, min S {positive[2]:.3e}, mu {positive[3:]}, "
                            f"lam {self.lam}")
        budget = 1.0 - self.lam - budget_use(self.wbar, self.mu_w) - budget_use(self.dbar, self.mu_d)
        if budget < -BUDGET_ATOL:
            failures.append(f"budget wbar^2 mu_w + dbar^2 mu_d <= 1 - lam violated by {-budget:.3e}")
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
                         n_solves=self.n_solves)

    def to_json_dict(self) -> dict:
        def lst(a):
            return np.asarray(a, dtype=float).tolist()

        keys = ("Phi", "Gamma", "Wf", "Uf", "K1", "K2", "K3", "V1", "V2", "P1", "P2", "G", "tau_max", "Cz")
        return {"certificate": "sector", **{k: lst(getattr(self, k)) for k in keys},
                "Ssec": lst(np.diag(self.Ssec)), "lam": self.lam, "bound_form": self.bound_form, **bound_fields(self),
                "bound": self.bound, "bound_per_joint": lst(self.bound_per_joint), "solver": self.solver,
                "solve_time_s": self.solve_time_s, "n_solves": self.n_solves,
                "ellipsoid": "xi' P1 xi + w~' P2 w~ <= 1",
                "inequality": "W - M' blkdiag(P1, P2) M >= 0 with W(psi, xi) = -Ssec G (docs/theory.md §11)"}


# ----------------------------------------------------------------------------------------------
# synthesis (scaled coordinates: xi = Sx xi_s, w = diag(wbar) w_n, delta = diag(dbar) delta_n)
# ----------------------------------------------------------------------------------------------
def _solve_at(data: dict, lam: float, solver, eps: float, select_gz: float | None = None):
    """One synthesis at fixed ``lam``; the unpacked variables or None (infeasible).

    ``select_gz=None``: minimise ``gz`` (stage 1). Otherwise (stage 2, docs/theory.md §7 and §11):
    ``gz <= select_gz`` and minimise the strictly convex ``sum_k weight_k x_k^2`` of the scaled
    decision vector (torque rows of ``Y``, ``X2`` divided by their region margins ``s``). Every LMI
    and the budget are imposed with the strictness ``eps``.
    """
    Phi, Gamma, Uf, AwF, Y2, Y3w, c, s, Cz = (data[k] for k in ("Phi", "Gamma", "Uf", "Aw", "Y2", "Y3w", "c", "s", "Cz"))
    N, m = Gamma.shape
    r = Uf.shape[1]
    ratio_d = data["dbar"]             # a number, or (r,) per component: the delta column is -P2 diag(dbar)
    per_joint = np.ndim(ratio_d) == 1
    fixed = data.get("K1s")            # a given feedback (the certificate of given gains): Y = K1 Q1
    layout = Layout()
    layout.add_sym("Q1", N)
    layout.add_sym("P2", r)
    if fixed is None:
        layout.add_full("Y", m, N)
    layout.add_full("X2", m, N)
    layout.add_diag("U", m)
    layout.add_sym("R", m)
    for name in ("mu_w", "mu_d"):
        layout.add_diag(name, r) if per_joint else layout.add_scalar(name)
    layout.add_scalar("gz")
    I_r = np.eye(r)

    def multiplier(value):   # mu I (a scalar variable) or diag(mu) (per-joint bounds)
        return value if per_joint else value * I_r

    def total(value):        # what the multiplier costs in the budget, per probe (k, 1)
        return np.sum(np.diagonal(value, axis1=1, axis2=2), axis=1, keepdims=True) if per_joint else value[:, 0]

    def certificate(v):
        Q1, P2, X2, U = v["Q1"], v["P2"], v["X2"], v["U"]
        Y = v["Y"] if fixed is None else fixed @ Q1
        W = block_diag(lam * Q1, lam * P2, multiplier(v["mu_w"]), multiplier(v["mu_d"]), 2.0 * U)
        W[..., -m:, :N] = X2 - Y
        W[..., :N, -m:] = transpose(X2 - Y)
        C = block([[Phi @ Q1 + Gamma @ Y, Y2, Y3w, np.zeros((N, r)), -Gamma @ U],
                   [np.zeros((r, N)), P2 @ AwF, np.zeros((r, r)), -P2 * ratio_d, np.zeros((r, m))]])
        big = block([[W, transpose(C)], [C, block_diag(Q1, P2)]])
        return big - eps * np.eye(big.shape[-1])

    def linear(v):   # the budget, R_ii <= 1 (region), S > 0, mu > 0 (a row per probe of the stack v)
        mu_w, mu_d = (np.diagonal(v[k], axis1=1, axis2=2) if per_joint else v[k][:, 0] for k in ("mu_w", "mu_d"))
        return np.concatenate([1.0 - lam - eps - total(v["mu_w"]) - total(v["mu_d"]),
                               1.0 - np.diagonal(v["R"], axis1=1, axis2=2),
                               np.diagonal(v["U"], axis1=1, axis2=2) - max(eps, U_MIN), mu_w - eps, mu_d - eps], axis=1)

    def region(v):   # every joint in one LMI: R >= D^-1 [X2 c] blkdiag(Q1, P2)^-1 [X2 c]' D^-1, R_ii <= 1
        Xs, cs = v["X2"] / s[:, None], c / s[:, None]
        M = block([[v["R"], Xs, cs], [transpose(Xs), v["Q1"], np.zeros((N, r))], [cs.T, np.zeros((r, N)), v["P2"]]])
        return M - eps * np.eye(M.shape[-1])

    def performance(v):   # Cz Q1 Cz' <= gamma_ref gz I (data["Cz"] carries 1 / sqrt(gamma_ref))
        return v["gz"] * np.eye(Cz.shape[0]) - Cz @ v["Q1"] @ Cz.T - eps * np.eye(Cz.shape[0])

    prog, x = lmi_program(layout, lambda v: [certificate(v), region(v), performance(v)])
    b = linear(layout.unpack(layout.probes()))          # linear(x) = b[0] + sum_i x_i (b[i + 1] - b[0]) >= 0
    prog.AddLinearConstraint((b[1:] - b[0]).T, -b[0], np.full(b.shape[1], np.inf), x)
    i_gz = layout.index("gz")
    if select_gz is None:
        prog.AddLinearCost(np.eye(layout.size)[i_gz], 0.0, x)
    else:
        prog.AddBoundingBoxConstraint(-np.inf, select_gz, x[i_gz])
        weights = selection_weights(layout, {"Y": data["s_orig"], "X2": data["s_orig"]})
        reference = np.zeros(layout.size)      # |x - x_ref|: the multiplier U = S^-1 is drawn to I, not to 0
        reference[layout.index("U"):layout.index("U") + m] = U_REFERENCE
        root = np.sqrt(weights)                # min |W^1/2 (x - x_ref)| as a second-order cone (systems.lmi_assembly)
        prog.AddL2NormCostUsingConicConstraint(np.diag(root), -root * reference, x)
    result = solve_accurately(solver, prog, {"chordal_decomposition_compact": False})
    if not result.is_success():
        return None
    values = np.asarray(result.GetSolution(x), dtype=float)
    return layout.unpack(values) if np.all(np.isfinite(values)) else None


def _state_scale(Gamma: np.ndarray) -> np.ndarray:
    """Positions 1, velocities |Gamma_v| / |Gamma_q| (~2 / T): balances the two halves of xi."""
    N, m = Gamma.shape
    ratio = np.linalg.norm(Gamma[m:]) / np.linalg.norm(Gamma[:m])
    return np.concatenate([np.ones(m), np.full(N - m, ratio)])


def _scaled_data(model: dict, Sx: np.ndarray, gamma_ref: float, region_fraction: float) -> dict:
    """The program's data in the coordinates ``xi = diag(Sx) xi_s``, ``w = diag(wbar) w_n``,
    ``delta = diag(dbar) delta_n``, ``gz = gz_orig / gamma_ref`` (a scalar bound: the same number on every component); ``model`` holds the validated inputs in
    original units (:func:`design_dob_gains_sector`), ``region_fraction`` the region LMI's tightening."""
    Phi, Gamma, Wf, Uf, K2, K3, Cz = (model[k] for k in ("Phi", "Gamma", "Wf", "Uf", "K2", "K3", "Cz"))
    inv = 1.0 / Sx
    Y2 = Gamma @ K2 @ Uf
    wbar, dbar = model["wbar"], model["dbar"]
    return {"Phi": inv[:, None] * Phi * Sx[None, :], "Gamma": inv[:, None] * Gamma, "Uf": inv[:, None] * Uf,
            "Aw": Wf + K3 @ Uf, "Y2": inv[:, None] * Y2, "Y3w": _scaled_columns(inv[:, None], Y2 + Uf, wbar),
            "c": model["c"],
            "s": model["s"] * (1.0 - float(region_fraction)), "s_orig": model["s"],
            "Cz": Cz * Sx[None, :] / math.sqrt(gamma_ref), "dbar": _delta_scale(dbar),
            "K2": K2, "K3": K3, "V2": model["V2"], "Wf": Wf, "Uf_orig": Uf, "Phi_orig": Phi,
            "Gamma_orig": Gamma, "Cz_orig": Cz, "tau_max": model["tau_max"], "wbar": wbar, "dbar_orig": dbar,
            "solver": model["solver"], "gamma_ref": float(gamma_ref),
            "K1": model.get("K1"), "K1s": None if model.get("K1") is None else model["K1"] * Sx[None, :]}


def _scaled_columns(row_scale: np.ndarray, matrix: np.ndarray, bound) -> np.ndarray:
    """``diag(row_scale) M`` times the bound: ``wbar`` (a number) or ``diag(wbar)`` on the right."""
    if np.ndim(bound) == 0:
        return bound * row_scale * matrix
    return row_scale * matrix * np.asarray(bound)[None, :]


def _delta_scale(dbar):
    """The scale of delta in the program (dbar; 1e-9 for dbar = 0, whose multiplier then costs nothing)."""
    if np.ndim(dbar) == 0:
        return dbar if dbar > 0 else 1e-9
    return np.where(np.asarray(dbar) > 0, dbar, 1e-9)


def _multipliers(v: dict, wbar, dbar) -> tuple:
    """mu_w, mu_d in original units (numbers, or the (r,) diagonals for per-joint bounds)."""
    if np.ndim(wbar) == 0:
        return float(v["mu_w"]) / wbar ** 2, float(v["mu_d"]) / (dbar ** 2 if dbar > 0 else 1e-18)
    dbar = np.asarray(dbar)
    return np.diag(v["mu_w"]) / wbar ** 2, np.diag(v["mu_d"]) / np.where(dbar > 0, dbar ** 2, 1e-18)


def _recover(v: dict, lam: float, Sx: np.ndarray, data: dict, history: list, start: float) -> SectorDesign:
    """Gains and certificate in original units from a scaled solution (module docstring)."""
    inv = 1.0 / Sx
    wbar, dbar, Cz = data["wbar"], data["dbar_orig"], data["Cz_orig"]
    Q1_s = v["Q1"]
    if data.get("K1s") is None:
        Y = v["Y"]
        K1 = np.linalg.solve(Q1_s, Y.T).T * inv[None, :]
    else:                                             # given gains: Y = K1 S Q1_s
        Y, K1 = data["K1s"] @ Q1_s, data["K1"]
    G = np.linalg.solve(Q1_s, (Y - v["X2"]).T).T * inv[None, :]
    Q1 = sym(Sx[:, None] * Q1_s * Sx[None, :])
    bound = performance_bound(Cz, Q1)
    mu_w, mu_d = _multipliers(v, wbar, dbar)
    return SectorDesign(K1=K1, K2=data["K2"], K3=data["K3"], V1=K1 - G, V2=data["V2"], Wf=data["Wf"],
                        Uf=data["Uf_orig"], Phi=data["Phi_orig"], Gamma=data["Gamma_orig"], Q1=Q1,
                        P1=sym(np.linalg.inv(Q1)), P2=sym(v["P2"]), G=G, Ssec=1.0 / np.diag(v["U"]),
                        lam=float(lam), mu_w=mu_w, mu_d=mu_d, wbar=wbar, dbar=dbar,
                        tau_max=data["tau_max"], Cz=Cz, bound=bound * (1 + 1e-9), solver=data["solver"],
                        solve_time_s=time.perf_counter() - start, n_solves=len(history), lam_history=tuple(history))


def _validated(Phi, Gamma, Wf, Uf, K2, V2, K3, tau_max, wbar, dbar, Cz, solver) -> dict:
    """The inputs of :func:`design_dob_gains_sector` as arrays in original units, with the region
    margins ``s = tau_max - max |(K2 Uf w)_i|`` over the bound on w (N m); ``ValueError`` /
    ``LmiInfeasibleError`` naming the input."""
    Phi, Gamma, Wf, Uf, K2, K3 = (np.asarray(a, dtype=float) for a in (Phi, Gamma, Wf, Uf, K2, K3))
    N, m = Gamma.shape
    tau_max = np.broadcast_to(np.asarray(tau_max, dtype=float), (m,)).copy()
    Cz = np.hstack([np.eye(m), np.zeros((m, N - m))]) if Cz is None else np.asarray(Cz, dtype=float)
    r = Uf.shape[1]
    wbar, dbar = as_bound("wbar", wbar, r), as_bound("dbar", dbar, r, positive=False)
    if form_of(wbar) != form_of(dbar):
        raise ValueError(f"dbar must have the form of wbar (a number each, or one bound per component of w each), "
                         f"got wbar {describe(wbar)}, dbar {describe(dbar)}")
    c = K2 @ Uf
    s = tau_max - bound_reach(c, wbar)
    if np.any(s <= 0):
        raise LmiInfeasibleError(f"tau_max too small for wbar = {describe(wbar)}: tau_max - max |(K2 Uf w)_i| = "
                                 f"{s.tolist()}")
    if solver != "clarabel":
        raise ValueError(f"solver must be 'clarabel' for the sector design (SCS is never trusted), got {solver!r}")
    return {"Phi": Phi, "Gamma": Gamma, "Wf": Wf, "Uf": Uf, "K2": K2, "K3": K3, "V2": np.asarray(V2, dtype=float),
            "Cz": Cz, "tau_max": tau_max, "wbar": wbar, "dbar": dbar, "c": c, "s": s, "solver": solver}


@noting_solver("the sector-form LMI design")
def design_dob_gains_sector(Phi, Gamma, Wf, Uf, K2, V2, K3, tau_max, wbar: float, dbar: float, Cz=None,
                            solver: str = "clarabel", lams=None, region_margin: float = 1e-3,
                            eps: float = 1e-5, select_slack: float = 1e-3,
                            lam_half_width: float = 0.02, K1=None) -> SectorDesign:
    """Certified sector-form design of K1 (and G, S): minimise the position-error bound, then select
    one point of the optimal face (docs/theory.md §7, §11).

    Args: ``Phi`` (N, N), ``Gamma`` (N, n), ``Wf`` (r, r), ``Uf`` (N, r), ``K2`` = ``V2`` (n, N),
    ``K3`` (r, N) (fixed, e.g. by pole placement), ``tau_max`` (n,) [N m], ``wbar`` > 0, ``dbar`` >= 0
    [w units]: numbers bound the 2-norms, (r,) vectors every component (per-joint form, module
    docstring), both in the same form; ``Cz`` (p, N) (default: the position rows). ``lams``: one value fixes the decay rate;
    several are the coarse grid of :func:`systems.lmi_program.refined_lam` (stencil half-width
    ``lam_half_width``); default (0.6, 0.75, 0.9) for n <= 4 and the single value 0.75 above (one
    stage-1 solve: the bound is flat around it, docs/decisions.md). Coordinates: positions 1,
    velocities |Gamma_v| / |Gamma_q|, all times sqrt of the optimal gz of a first solve (a value).
    At the chosen ``lam``: ``gz* = min gz``, then ``gz <= (1 + select_slack) gz*`` and the minimum
    of the weighted |x|^2 of the scaled decision vector (unique, continuous in the data); every LMI
    strict by ``eps``. ``region_margin``: the region LMI is solved with ``tau_i - wbar |(K2 Uf)_i|``
    reduced by this fraction, 1e-2 on a second try if the numpy re-check fails. Raises
    ``systems.lmi.LmiInfeasibleError`` when no trial is feasible, ``CertificateError`` when the numpy
    re-check fails.
    """
    model = _validated(Phi, Gamma, Wf, Uf, K2, V2, K3, tau_max, wbar, dbar, Cz, solver)
    if K1 is not None:
        model["K1"] = np.asarray(K1, dtype=float).copy()
        if model["K1"].shape != (model["Gamma"].shape[1], model["Gamma"].shape[0]):
            raise ValueError(f"K1 must have shape {(model['Gamma'].shape[1], model['Gamma'].shape[0])}, "
                             f"got {model['K1'].shape}")
    m = model["Gamma"].shape[1]
    lams = ((0.6, 0.75, 0.9) if m <= 4 else (0.75,)) if lams is None else tuple(float(v) for v in lams)
    if not lams or not all(0.0 < v < 1.0 for v in lams):
        raise ValueError(f"lams must be values in (0, 1), got {lams}")
    search = _SectorSearch(model, eps, region_margin)
    infeasible = (f"sector LMI infeasible at lam = {list(lams)} (wbar = {describe(model['wbar'])}, "
                  f"dbar = {describe(model['dbar'])})")
    # 1. coordinates: one stage-1 solve's optimal value (widened when the single default trial fails)
    first = [lams[len(lams) // 2]] + [v for v in lams if v != lams[len(lams) // 2]]
    first += [v for v in (0.5, 0.9) if len(lams) == 1 and v not in lams]
    gamma_ref = next((g for g in (search.trial(v, strictness=REFERENCE_EPS)[1] for v in first) if math.isfinite(g)),
                     math.inf)
    if not math.isfinite(gamma_ref):
        raise LmiInfeasibleError(infeasible)
    search.use(gamma_ref)
    # 2. the decay rate: fixed, or the deterministic parabolic rule
    if len(lams) == 1 and math.isfinite(search.history[0][1]):
        lam = lams[0]
    else:
        lam = refined_lam(search.optimum, lams if len(lams) > 1 else (lams[0], 0.5, 0.9), lam_half_width)
    gz_star = search.optimum(lam) if lam is not None else math.inf
    if not math.isfinite(gz_star):
        raise LmiInfeasibleError(infeasible)
    # given gains: the stage-1 optimum is the certificate (its bound a value); the selection picks gains
    design = search.select(lam, gz_star, select_slack, (region_margin, 1e-2), select=K1 is None)
    design.verify()
    object.__setattr__(design, "n_solves", search.solves)
    object.__setattr__(design, "solve_time_s", time.perf_counter() - search.start)
    return design


class _SectorSearch:
    """The solves of one sector design: the scaled coordinates in use, the stage-1 optimum per lam
    (cached), the (lam, bound) history and the solve count."""

    def __init__(self, model: dict, eps: float, region_margin: float):
        from pydrake.solvers import ClarabelSolver

        self.model, self.eps, self.region_margin = model, eps, region_margin
        self.engine = ClarabelSolver()
        self.start = time.perf_counter()
        self.history: list[tuple[float, float]] = []
        self.cache: dict[float, float] = {}
        self.solves = 0
        self.S0 = _state_scale(model["Gamma"])
        self.Sx, self.data = self.S0, _scaled_data(model, self.S0, 1.0, region_margin)

    def use(self, gamma_ref: float, fraction: float | None = None) -> None:
        """Coordinates scaled by sqrt(gamma_ref); the region LMI's margin reduced by ``fraction``."""
        self.Sx = self.S0 * math.sqrt(gamma_ref)
        self.data = _scaled_data(self.model, self.Sx, gamma_ref, self.region_margin if fraction is None else fraction)

    def trial(self, lam: float, select_gz: float | None = None, strictness: float | None = None):
        """One solve at ``lam`` (stage 1, or the selection at gz <= select_gz): (solution or None, gz)."""
        v = _solve_at(self.data, lam, self.engine, self.eps if strictness is None else strictness, select_gz)
        gz = math.inf if v is None else max(v["gz"], 0.0) * self.data["gamma_ref"]
        self.solves += 1
        if select_gz is None:
            self.history.append((float(lam), math.sqrt(gz)))
        return v, gz

    def optimum(self, lam: float) -> float:
        """The stage-1 optimal gz at ``lam`` (cached)."""
        if lam not in self.cache:
            self.cache[lam] = self.trial(lam)[1]
        return self.cache[lam]

    def select(self, lam: float, gz_star: float, select_slack: float, fractions: tuple[float, ...],
               select: bool = True) -> SectorDesign:
        """Selection in coordinates scaled by sqrt(gz*), recovery and numpy re-check; a tighter region
        margin on a second try. ``select`` False: the stage-1 point only (given gains)."""
        design = None
        for fraction in fractions:
            self.use(gz_star, fraction)
            v, _ = self.trial(lam, select_gz=1.0 + select_slack) if select else (None, None)
            if v is not None:
                design = _recover(v, lam, self.Sx, self.data, self.history, self.start)
                if design.check()[0].passed:
                    break
            v, _ = self.trial(lam)         # the selection failed (numerically, or its point fails the check): stage 1
            if v is not None:
                design = _recover(v, lam, self.Sx, self.data, self.history, self.start)
                if design.check()[0].passed:
                    break
        if design is None:
            raise LmiInfeasibleError(f"sector LMI: no solution at lam = {lam:.4f} (wbar = {describe(self.model['wbar'])})")
        return design
