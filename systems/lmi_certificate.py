"""The vertex-form certificate of the bounded DOB design and its independent numpy check
(docs/theory.md §7, docs/certificate.md); plain numpy, no solver.

:func:`vertex_lmi` is the shape of one vertex LMI, shared by the program (``systems.lmi_assembly``)
and the check (:func:`_check_design`); :func:`saturation_vertices` the ``2^n`` diagonal 0/1
matrices ``Dl`` of Lemma 4.1 (the paper's "2n" is erratum E6). :class:`DobDesign` holds the gains
with their Lyapunov data; :meth:`DobDesign.verify` recomputes every condition from the design's
fields with numpy eigenvalues (never from the solver's status: SCS has been seen to report success
on violated LMIs) and raises :class:`CertificateError` naming what failed. Public names are
re-exported by ``systems.lmi``.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from systems.dob import DobGains
from systems.linalg import spectral_radius
from systems.lmi_bounds import budget_use, form_of, reach as bound_reach, unmatched_basis, weight
from systems.lmi_program import block, block_diag, sym, transpose

# Allowances of the numpy check (both certificate forms), in original units. The designs impose the
# LMIs and the budget strictly (eps I, eps = 1e-6 in scaled coordinates, 100x Clarabel's 1e-8), so a
# design met to the solver's accuracy passes with these to spare: they cover the roundings of the
# recovery to original units. Not so the initial errors' LMI of the vertex design, imposed without
# eps: a point the selection presses onto the ellipsoid's boundary ends at the solver's accuracy
# (measured 1 + 6.1e-9 > 1 + LEVEL_ATOL with K3="joint") and the design raises CertificateError.
BUDGET_ATOL = 1e-9    # 1 - lam - wbar^2 mu_w - dbar^2 mu_d - ebar^2 mu_e >= -BUDGET_ATOL
BOUND_RTOL = 1e-6     # recomputed sqrt(lambda_max(Cz P1^-1 Cz')) <= reported bound (1 + BOUND_RTOL) + 1e-12:
#                       the vertex design reports the value of the same Q1 (measured 4e-16 apart), the sector
#                       design its value times (1 + 1e-9); the rest is margin for the roundings of P1^-1
LEVEL_ATOL = 1e-9     # V(xi0, w~0) <= 1 + LEVEL_ATOL for each stated initial error

__all__ = [
    "LmiInfeasibleError", "CertificateError", "Certificate", "DobDesign", "performance_bound", "saturation_vertices",
    "vertex_lmi", "joint_bounds", "bound_fields",
]


class LmiInfeasibleError(ValueError):
    """The LMI has no solution for the given data (names the data that makes it infeasible)."""


class CertificateError(ValueError):
    """An LMI solution failed the independent numpy check (names the condition that failed)."""


def saturation_vertices(n: int) -> list[np.ndarray]:
    """The ``2^n`` diagonal 0/1 matrices ``Dl`` of Lemma 4.1 (the paper's "2n" is erratum E6)."""
    if int(n) != n or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    return [np.diag(np.array(bits, dtype=float)) for bits in itertools.product((1.0, 0.0), repeat=int(n))]


def vertex_lmi(columns: list[tuple[np.ndarray, np.ndarray, np.ndarray]], Q1: np.ndarray, P2: np.ndarray) -> np.ndarray:
    """One vertex LMI of docs/theory.md §7 in its ``>= 0`` form::

        [[blockdiag(L_j),  C'],          C = [[Cxi_1, Cxi_2, ...],
         [C,   blockdiag(Q1, P2)]]            [Cw_1,  Cw_2,  ...]]

    ``columns``: one ``(L_j, Cxi_j, Cw_j)`` per signal, in the order xi, w~, w, [delta], [e]: its
    diagonal block and its entries in the xi(k+1) row (in Q1 coordinates) and the w~(k+1) row
    (multiplied by P2). Used by the program and by the numpy check alike. Any block may be a stack
    ``(k, rows, cols)`` (the program evaluates all its probes at once,
    :func:`systems.lmi_program.affine_lmis`); the result is then a stack of ``k`` LMIs.
    """
    L = block_diag(*[column[0] for column in columns])
    C = block([[column[1] for column in columns], [column[2] for column in columns]])
    return block([[L, transpose(C)], [C, block_diag(Q1, P2)]])


def performance_bound(Cz: np.ndarray, Q1: np.ndarray) -> float:
    """``sqrt(lambda_max(Cz Q1 Cz'))``: the largest ``|Cz xi|`` on the ellipsoid ``xi' Q1^-1 xi <= 1``
    (docs/theory.md §7), the certified bound of both certificate forms (``Cz`` (p, N), ``Q1`` (N, N))."""
    return math.sqrt(max(0.0, float(np.linalg.eigvalsh(sym(Cz @ Q1 @ Cz.T))[-1])))


def joint_bounds(Cz: np.ndarray, Q1: np.ndarray) -> np.ndarray:
    """``sqrt(Cz_i Q1 Cz_i')`` per row i of ``Cz``: the largest ``|(Cz xi)_i|`` on ``xi' Q1^-1 xi <= 1``
    (the per-joint error bounds beside :func:`performance_bound`, which bounds the 2-norm)."""
    return np.sqrt(np.maximum(0.0, np.einsum("ij,jk,ik->i", Cz, Q1, Cz)))


def bound_fields(design) -> dict:
    """wbar, dbar, mu_w, mu_d of a design for ``dob_design.json``: numbers (scalar form) or lists
    (per-joint form)."""
    def value(v):
        return float(v) if np.ndim(v) == 0 else np.asarray(v, dtype=float).tolist()

    return {name: value(getattr(design, name)) for name in ("wbar", "dbar", "mu_w", "mu_d")}


def _min_eig(matrix: np.ndarray) -> float:
    return float(np.linalg.eigvalsh(sym(matrix))[0])


def _jacobi_min_eig(matrix: np.ndarray) -> float:
    """Min eigenvalue after the congruence ``D^-1/2 M D^-1/2`` with ``D = |diag(M)|``.

    Positive definiteness is invariant under congruence with a positive diagonal; the scaling makes
    the check meaningful when blocks are in very different units (rad vs rad/s vs N m).
    """
    matrix = sym(np.asarray(matrix, dtype=float))
    diagonal = np.diag(matrix)
    if np.any(diagonal <= 0.0):      # a non-positive diagonal entry: not positive definite
        return min(_min_eig(matrix), float(np.min(diagonal)))
    scale = 1.0 / np.sqrt(diagonal)
    return _min_eig(matrix * scale[:, None] * scale[None, :])


@dataclass(frozen=True)
class Certificate:
    """Result of the independent numpy check of a design (all in original units).

    ``vertex_lmi_min_eigenvalues``: min eigenvalue of each vertex LMI of docs/theory.md §7 (the ``>= 0``
    form, Jacobi-scaled) at the recovered gains; must be > 0. ``max_lmi_eigenvalue`` is the same
    number in the paper's ``< 0`` sign convention: the largest eigenvalue of ``-LMI`` over all
    vertices (must be < 0); ``worst_lmi_margin = -max_lmi_eigenvalue``.
    ``dissipation_margins``: min eigenvalue of ``D^-1/2 (D - M' Pbar M) D^-1/2`` per vertex, the
    same condition without the Schur complement (dimensionless, in (0, 1]).
    """

    n_vertices: int
    vertex_lmi_min_eigenvalues: tuple[float, ...]
    dissipation_margins: tuple[float, ...]
    max_lmi_eigenvalue: float
    worst_lmi_margin: float
    budget_margin: float                      # 1 - lam - wbar^2 mu_w - dbar^2 mu_d - ebar^2 mu_e  (>= 0)
    linear_region_margins: tuple[float, ...]  # tau_max_i - max |v_i| over E and |w| <= wbar (> 0)
    vertex_spectral_radii: tuple[float, ...]
    max_vertex_spectral_radius: float
    observer_spectral_radius: float
    bound_recomputed: float                   # sqrt(lambda_max(Cz P1^-1 Cz'))
    initial_error_levels: tuple[float, ...]   # V(xi0, w~0) of each initial error (<= 1)
    passed: bool = True

    def summary(self) -> str:
        return (
            f"{self.n_vertices} vertices, worst LMI min eig {self.worst_lmi_margin:.3e} "
            f"(max eig of -LMI {self.max_lmi_eigenvalue:.3e}), dissipation margin {min(self.dissipation_margins):.3e}, "
            f"budget margin {self.budget_margin:.3e}, linear-region margins "
            f"{', '.join(f'{value:.3e}' for value in self.linear_region_margins)} N m, "
            f"max vertex spectral radius {self.max_vertex_spectral_radius:.4f}, "
            f"observer spectral radius {self.observer_spectral_radius:.4f}, bound {self.bound_recomputed:.4g}"
        )


def _vertex_conditions(d: "DobDesign", Q1: np.ndarray) -> tuple[list[float], list[float], list[float]]:
    """Per saturation vertex: min eigenvalue of the LMI of docs/theory.md §7 (Jacobi-scaled), the
    dissipation margin ``min eig D^-1/2 (D - M' Pbar M) D^-1/2`` and the closed loop's spectral radius."""
    N, n = d.Gamma.shape
    r = d.Uf.shape[1]
    P1, P2, lam = d.P1, d.P2, d.lam
    I_n = np.eye(n)
    observer = d.Wf + d.K3 @ d.Uf
    Pbar = block_diag(P1, P2)
    # inputs (diagonal block, xi(k+1) entry, w~(k+1) entry): w; delta (w~ -= delta); e (xi += e, w~ -= K3 e);
    # mu I for scalar bounds, diag(mu) for per-joint bounds (systems.lmi_bounds)
    inputs = [(weight(d.mu_w, r), None, np.zeros((r, r)))]
    if np.any(np.asarray(d.dbar) > 0.0):
        inputs.append((weight(d.mu_d, r), np.zeros((N, r)), -np.eye(r)))
    if d.ebar > 0.0:
        inputs.append((d.mu_e * np.eye(N), np.eye(N), -d.K3))
    if d.rbar > 0.0:                     # the reference's unmatched part r = Pi rho: xi += Pi rho only
        Pi = unmatched_basis(d.Gamma)
        inputs.append((d.mu_r * np.eye(Pi.shape[1]), Pi, np.zeros((r, Pi.shape[1]))))
    D = block_diag(lam * P1, lam * P2, *[diagonal for diagonal, _, _ in inputs])
    D_evals, D_vecs = np.linalg.eigh(sym(D))
    D_inv_sqrt = D_vecs @ np.diag(1.0 / np.sqrt(np.maximum(D_evals, 1e-300))) @ D_vecs.T

    lmi_mins, diss, radii = [], [], []
    X1, X2, X3 = d.K1 @ Q1, d.V1 @ Q1, P2 @ d.K3
    Aw = P2 @ d.Wf + X3 @ d.Uf
    for index, Dl in enumerate(saturation_vertices(n)):
        Dm = I_n - Dl
        A_cl = d.Phi + d.Gamma @ (Dl @ d.K1 + Dm @ d.V1)
        Y2 = d.Gamma @ (Dl @ d.K2 + Dm @ d.V2) @ d.Uf
        Y3 = Y2 + d.Uf
        radii.append(spectral_radius(A_cl))
        extra = [(block, Y3 if xi_entry is None else xi_entry, w_entry) for block, xi_entry, w_entry in inputs]
        # dissipation form: D - M' Pbar M >= 0, M the one-step map of (xi, w~, inputs)
        M = np.block([[A_cl, Y2] + [xi_entry for _, xi_entry, _ in extra],
                      [np.zeros((r, N)), observer] + [w_entry for _, _, w_entry in extra]])
        diss.append(_min_eig(D_inv_sqrt @ (D - M.T @ Pbar @ M) @ D_inv_sqrt))
        # the LMI of docs/theory.md §7 itself, at Q1 = P1^-1, X1 = K1 Q1, X2 = V1 Q1, X3 = P2 K3
        A1 = d.Phi @ Q1 + d.Gamma @ Dl @ X1 + d.Gamma @ Dm @ X2
        columns = [(lam * Q1, A1, np.zeros((r, N))), (lam * P2, Y2, Aw)]
        columns += [(block, xi_entry, P2 @ w_entry) for block, xi_entry, w_entry in extra]
        lmi_mins.append(_jacobi_min_eig(vertex_lmi(columns, Q1, P2)))
    return lmi_mins, diss, radii


def _check_design(d: "DobDesign", tol: float = 0.0) -> tuple[Certificate, list[str]]:
    """Recompute every condition of the certificate with numpy; return it and the failures."""
    N, n = d.Gamma.shape
    r = d.Uf.shape[1]
    failures: list[str] = []
    P1, P2 = d.P1, d.P2
    Q1 = np.linalg.inv(P1)
    lam, mu_w, mu_d, mu_e = d.lam, d.mu_w, d.mu_d, d.mu_e
    with_delta, with_e, with_r = bool(np.any(np.asarray(d.dbar) > 0.0)), d.ebar > 0.0, d.rbar > 0.0
    observer = d.Wf + d.K3 @ d.Uf
    if (_min_eig(P1) <= 0 or _min_eig(P2) <= 0 or np.min(mu_w) <= 0 or (with_delta and np.min(mu_d) <= 0)
            or (with_e and mu_e <= 0) or (with_r and d.mu_r <= 0) or not (0 < lam < 1)):
        failures.append(
            f"Lyapunov data not positive: min eig P1 {_min_eig(P1):.3e}, min eig P2 {_min_eig(P2):.3e}, "
            f"min mu_w {np.min(mu_w):.3e}, min mu_d {np.min(mu_d):.3e}, mu_e {mu_e:.3e}, lam {lam:.4f}"
        )
    lmi_mins, diss, radii = _vertex_conditions(d, Q1)
    vertices = saturation_vertices(n)
    for index, (value, margin) in enumerate(zip(lmi_mins, diss)):
        if not (value > tol and margin > tol):
            failures.append(
                f"vertex LMI {index} (D = diag{tuple(int(x) for x in np.diag(vertices[index]))}) "
                f"not positive definite: min eigenvalue {value:.3e}, dissipation margin {margin:.3e}"
            )
    for index, radius in enumerate(radii):
        if not radius < 1.0:
            failures.append(f"vertex closed loop {index} has spectral radius {radius:.4f} >= 1")
    observer_radius = spectral_radius(observer)
    if not observer_radius < 1.0:
        failures.append(f"observer Wf + K3 Uf has spectral radius {observer_radius:.4f} >= 1")
    budget = (1.0 - lam - budget_use(d.wbar, mu_w) - (budget_use(d.dbar, mu_d) if with_delta else 0.0)
              - (d.ebar**2 * mu_e if with_e else 0.0) - (d.rbar**2 * d.mu_r if with_r else 0.0))
    if budget < -BUDGET_ATOL:
        failures.append(f"budget wbar^2 mu_w + dbar^2 mu_d + ebar^2 mu_e + rbar^2 mu_r <= 1 - lam violated by {-budget:.3e}")
    V2Uf = d.V2 @ d.Uf
    P2_inv = np.linalg.inv(P2)
    w_reach = bound_reach(V2Uf, d.wbar)
    margins = []
    for i in range(n):
        reach = w_reach[i] + math.sqrt(
            max(0.0, float(d.V1[i] @ Q1 @ d.V1[i] + V2Uf[i] @ P2_inv @ V2Uf[i]))
        )
        margins.append(float(d.tau_max[i] - reach))
        if not margins[-1] > 0.0:
            failures.append(
                f"linear region of joint {i}: |V1 xi + V2 F_hat| can reach {reach:.4f} > tau_max[{i}] = {d.tau_max[i]:g}"
            )
    bound = performance_bound(d.Cz, Q1)
    if bound > d.bound * (1.0 + BOUND_RTOL) + 1e-12:
        failures.append(f"performance bound: recomputed {bound:.6g} exceeds the reported bound {d.bound:.6g}")
    levels = []
    for row in d.initial_errors:
        xi0, wt0 = row[:N], row[N:]
        levels.append(float(xi0 @ P1 @ xi0 + wt0 @ P2 @ wt0))
        if levels[-1] > 1.0 + LEVEL_ATOL:
            failures.append(f"initial error {tuple(np.round(row, 6))} outside the ellipsoid (level {levels[-1]:.4f} > 1)")
    worst = float(min(lmi_mins))
    certificate = Certificate(
        n_vertices=len(vertices),
        vertex_lmi_min_eigenvalues=tuple(float(v) for v in lmi_mins),
        dissipation_margins=tuple(float(v) for v in diss),
        max_lmi_eigenvalue=-worst,
        worst_lmi_margin=worst,
        budget_margin=float(budget),
        linear_region_margins=tuple(margins),
        vertex_spectral_radii=tuple(float(v) for v in radii),
        max_vertex_spectral_radius=float(max(radii)),
        observer_spectral_radius=observer_radius,
        bound_recomputed=bound,
        initial_error_levels=tuple(levels),
        passed=not failures,
    )
    return certificate, failures


class BoundForms:
    """What both certificate forms (``DobDesign``, ``systems.lmi_sector.SectorDesign``) say of their bounds,
    from their ``wbar``, ``Cz`` and ``Q1``."""

    @property
    def bound_form(self) -> str:
        """``"scalar"`` (2-norm bounds) or ``"per_joint"`` (one bound per component of w)."""
        return form_of(self.wbar)

    @property
    def bound_per_joint(self) -> np.ndarray:
        """``b_i = sqrt(Cz_i Q1 Cz_i')``: the largest ``|(Cz xi)_i|`` on E, per row of Cz [rad]."""
        return joint_bounds(self.Cz, self.Q1)


@dataclass(frozen=True, eq=False)
class DobDesign(BoundForms, DobGains):
    """Gains of the bounded DOB controller with their invariant-ellipsoid certificate.

    All matrices in original units (rad, rad/s, N m; ``w`` in the units of the disturbance model).
    Certificate ellipsoid ``E = {xi' P1 xi + w~' P2 w~ <= 1}`` (``P1 = Q1^-1``); on ``E`` and with
    ``|w| <= wbar``, ``|delta| <= dbar`` and (when ``ebar > 0``) the unmatched part of the lumped
    disturbance ``|e| <= ebar`` the state stays in ``E``, the saturation stays in the convex hull
    of Lemma 4.2 and ``|Cz xi_e| <= bound``. Whether a run meets these hypotheses is checked by
    ``diagrams.results.certificate.check_run`` (docs/certificate.md). Arrays are read-only.
    """

    Q1: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    lam: float
    mu_w: float | np.ndarray      # a number (scalar bounds) or the diagonal of diag(mu_w) (per-joint bounds)
    mu_d: float | np.ndarray
    wbar: float | np.ndarray      # a bound on |w|_2, or one per component |w_i| <= wbar_i (systems.lmi_bounds)
    dbar: float | np.ndarray
    tau_max: np.ndarray
    Cz: np.ndarray
    bound: float
    solver: str
    solve_time_s: float
    n_solves: int = 0
    k3_mode: str = "pole"
    state_scale: np.ndarray = field(default_factory=lambda: np.zeros(0))
    initial_errors: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    lam_history: tuple[tuple[float, float], ...] = ()   # (lam, sqrt(gamma_z) or inf) of every solve
    ebar: float = 0.0                                    # bound on |e|, the unmatched part of F (0: not modelled)
    mu_e: float = 0.0
    rbar: float = 0.0                                    # bound on |r|, the reference's unmatched part (0: not modelled)
    mu_r: float = 0.0
    solver_statuses: tuple[tuple[str, int], ...] = ()    # (solver status, count) over every solve
    certificate: Certificate | None = None

    @property
    def n_vertices(self) -> int:
        return 2 ** self.Gamma.shape[1]

    def verify(self) -> Certificate:
        """Recompute the certificate with numpy; raise :class:`CertificateError` naming what failed."""
        certificate, failures = _check_design(self)
        if failures:
            raise CertificateError("DOB design certificate failed: " + "; ".join(failures))
        return certificate

    def to_json_dict(self) -> dict:
        def lst(a):
            return np.asarray(a, dtype=float).tolist()

        return {
            "certificate": "vertex",
            "Phi": lst(self.Phi), "Gamma": lst(self.Gamma), "Wf": lst(self.Wf), "Uf": lst(self.Uf),
            "K1": lst(self.K1), "K2": lst(self.K2), "K3": lst(self.K3), "V1": lst(self.V1), "V2": lst(self.V2),
            "P1": lst(self.P1), "P2": lst(self.P2),
            "lam": float(self.lam), "bound_form": self.bound_form, **bound_fields(self),
            "ebar": float(self.ebar), "mu_e": float(self.mu_e), "rbar": float(self.rbar), "mu_r": float(self.mu_r),
            "tau_max": lst(self.tau_max),
            "Cz": lst(self.Cz), "bound": float(self.bound), "bound_per_joint": lst(self.bound_per_joint),
            "solver": self.solver, "solve_time_s": float(self.solve_time_s), "n_solves": int(self.n_solves),
            "k3_mode": self.k3_mode,
            "solver_statuses": {status: int(count) for status, count in self.solver_statuses},
            "ellipsoid": "xi' P1 xi + w~' P2 w~ <= 1",
        }
