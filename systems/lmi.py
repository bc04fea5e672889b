"""LMI design of the bounded disturbance-observer controller (Section 5 of the paper, corrected).

Plain numpy plus :class:`pydrake.solvers.MathematicalProgram`; no ``LeafSystem`` here.

The closed loop of the paper (eqs. 55-60), per saturation vertex ``l``:

    xi(k+1) = (Phi + Gamma (Dl K1 + Dl- V1)) xi(k) + Y2_l w~(k) + Y3_l w(k)
    w~(k+1) = (Wf + K3 Uf) w~(k) - delta(k)

with ``Y2_l = Gamma (Dl K2 + Dl- V2) Uf`` and ``Y3_l = Y2_l + Uf`` (eq. 58), where ``Dl`` runs over the
``2^n`` diagonal 0/1 matrices (Lemma 4.1; the paper says ``2n``, erratum E6) and ``Dl- = I - Dl``.

What is implemented (docs/theory.md §7):

* :func:`theorem_5_1` builds the paper's condition ``S4 < 0`` (eq. 68) exactly as printed. Its
  (3, 3) block is the zero matrix, so ``S4`` can never be negative definite: the program is
  infeasible for any data (erratum E7). The function returns the solver's verdict, it does not raise.
* :func:`design_dob_gains` solves the corrected invariant-ellipsoid (input-to-state) LMI: ``w`` is a
  bounded input ``|w| <= wbar`` and the exosystem may be inexact, ``w(k+1) = Wf w(k) + delta(k)``
  with ``|delta| <= dbar``. With the Lyapunov function ``V = xi' Q1^-1 xi + w~' P2 w~`` it imposes
  ``V(k+1) <= lam V(k) + mu_w |w|^2 + mu_d |delta|^2 (+ mu_e |e|^2)`` at every vertex, the budget
  ``wbar^2 mu_w + dbar^2 mu_d (+ ebar^2 mu_e) <= 1 - lam`` (so ``E = {V <= 1}`` is invariant; ``e``
  is the optional unmatched input, ``xi(k+1) += e``, ``w~(k+1) -= K3 e``), the linear-region
  condition of the saturation lemma (Lemma 4.2, Definition 4.1) on ``E`` for every joint and the
  performance bound ``|Cz xi| <= sqrt(gamma_z)`` on ``E``. Every design is verified independently
  with numpy eigenvalues (:meth:`DobDesign.verify`); an uncertified design raises :class:`CertificateError`.

Selection rule (docs/theory.md §7): the optimum of ``gamma_z`` is a flat face, so the design is
defined by deterministic steps that move continuously with the data: coordinates ``xi = c S0 xi_s``
(``S0`` positions vs velocities from ``Gamma``, ``c^2`` the optimal value of one first solve),
``w = wbar w_s``, ``w~ = wbar w~_s``, ``delta = dbar delta_s``; the decay rate ``lam`` by the fixed
parabolic rule :func:`systems.lmi_program.refined_lam`; ``gamma* = min gamma_z`` there; then, with
``gamma_z <= (1 + polish_slack) gamma*``, the minimiser of the strictly convex weighted norm of the
scaled decision vector (unique). Every LMI and the budget are strict by ``eps``; Clarabel runs until
it reports ``Solved`` (:func:`solve_accurately`). Each LMI is written once as a function of the named
decision matrices (:func:`vertex_lmi` and ``_build_program``); its Drake coefficient matrices come
from one stacked evaluation at every probe (:mod:`systems.lmi_program`).

Never trust a solver's status for a certificate: SCS has been seen to report success on violated
LMIs (min eigenvalue -70). The status only steers the design (which solves count); the certificate is
the numpy check.
"""
from __future__ import annotations

import contextlib
import itertools
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from systems.dob import DobGains
from systems.lmi_program import Layout, block, block_diag, lmi_program, refined_lam, selection_weights, sym, transpose
from systems.validation import (
    require_choice,
    require_finite,
    require_in_interval,
    require_nonnegative,
    require_positive,
    require_square,
)

__all__ = [
    "LmiInfeasibleError",
    "CertificateError",
    "Certificate",
    "DobDesign",
    "Theorem51Result",
    "design_dob_gains",
    "default_disturbance_model",
    "observer_gain_for_pole",
    "saturation_vertices",
    "theorem_5_1",
    "SOLVERS",
]

SOLVERS = ("clarabel", "csdp", "scs")


class LmiInfeasibleError(ValueError):
    """The LMI has no solution for the given data (names the data that makes it infeasible)."""


class CertificateError(ValueError):
    """An LMI solution failed the independent numpy check (names the condition that failed)."""


# ----------------------------------------------------------------------------------------------
# small helpers
# ----------------------------------------------------------------------------------------------


def saturation_vertices(n: int) -> list[np.ndarray]:
    """The ``2^n`` diagonal 0/1 matrices ``Dl`` of Lemma 4.1 (the paper's "2n" is erratum E6)."""
    if int(n) != n or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    return [np.diag(np.array(bits, dtype=float)) for bits in itertools.product((1.0, 0.0), repeat=int(n))]


def spectral_radius(matrix: np.ndarray) -> float:
    """max |eigenvalue| of a square matrix (0 for an empty one)."""
    matrix = np.asarray(matrix, dtype=float)
    return float(np.max(np.abs(np.linalg.eigvals(matrix)))) if matrix.size else 0.0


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


def _as_vector(name: str, value: object, size: int) -> np.ndarray:
    array = require_finite(name, value)
    if array.shape == ():
        return np.full(size, float(array))
    if array.shape != (size,):
        raise ValueError(f"{name} must be a scalar or have shape ({size},), got shape {array.shape}")
    return array.astype(float)


def _matrix(name: str, value: object, rows: int | None = None, cols: int | None = None, why: str = "") -> np.ndarray:
    array = require_finite(name, value)
    if array.ndim != 2:
        raise ValueError(f"{name} must be a 2-D matrix, got shape {array.shape}")
    expected = (rows if rows is not None else array.shape[0], cols if cols is not None else array.shape[1])
    if array.shape != expected:
        raise ValueError(f"{name} must have shape {expected}{' (' + why + ')' if why else ''}, got shape {array.shape}")
    return array.astype(float)


def _frozen(array: np.ndarray) -> np.ndarray:
    out = np.array(array, dtype=float, copy=True)
    out.flags.writeable = False
    return out


def _make_solver(name: str):
    from pydrake.solvers import ClarabelSolver, CsdpSolver, ScsSolver

    solver = {"clarabel": ClarabelSolver, "csdp": CsdpSolver, "scs": ScsSolver}[name]()
    if not (solver.available() and solver.enabled()):
        raise ValueError(f"solver {name!r} is not available/enabled in this Drake build")
    return solver


# ----------------------------------------------------------------------------------------------
# disturbance model (docs/theory.md §6)
# ----------------------------------------------------------------------------------------------


def observer_gain_for_pole(Wf: np.ndarray, Uf: np.ndarray, observer_pole: float = 0.5) -> np.ndarray:
    """``K3`` with ``Wf + K3 Uf = observer_pole I`` (pole placement of the observer error, eq. 57).

    ``K3 = (observer_pole I - Wf) pinv(Uf)``; exact when ``Uf`` has full column rank (e.g.
    ``Uf = Gamma_hat`` or ``Uf = I``). Raises ``ValueError`` naming ``Uf`` otherwise.
    """
    Wf = require_square("Wf", Wf)
    Uf = _matrix("Uf", Uf, cols=Wf.shape[0])
    pole = require_in_interval("observer_pole", observer_pole, 0.0, 1.0, low_open=False, high_open=True)
    K3 = (pole * np.eye(Wf.shape[0]) - Wf) @ np.linalg.pinv(Uf)
    achieved = Wf + K3 @ Uf
    if not np.allclose(achieved, pole * np.eye(Wf.shape[0]), atol=1e-9 * max(1.0, np.abs(Wf).max())):
        raise ValueError(
            f"Uf must have full column rank to place the observer pole at {pole:g} "
            f"(rank {np.linalg.matrix_rank(Uf)} < {Uf.shape[1]}); pass K3 explicitly or K3='joint'"
        )
    return K3


def default_disturbance_model(Gamma: np.ndarray, observer_pole: float = 0.5):
    """The project's disturbance exosystem (docs/theory.md §6), replacing the paper's unstable ``Wf`` (E8).

    ``w`` in R^n in torque units (a slowly varying matched disturbance): ``Wf = I_n``,
    ``Uf = Gamma_hat``, ``K2 = V2 = -pinv(Gamma_hat)`` (so ``K2 F_hat = -w_hat`` cancels it) and
    ``K3 = -(1 - observer_pole) pinv(Gamma_hat)`` so that ``Wf + K3 Uf = observer_pole I``
    (``K3 = -0.5 pinv(Gamma_hat)`` for the default pole 0.5).

    Returns ``(Wf, Uf, K2, V2, K3)``.
    """
    Gamma = require_finite("Gamma", Gamma)
    if Gamma.ndim != 2 or Gamma.shape[0] < Gamma.shape[1]:
        raise ValueError(f"Gamma must be a tall (2n, n) matrix, got shape {Gamma.shape}")
    if np.linalg.matrix_rank(Gamma) < Gamma.shape[1]:
        raise ValueError(f"Gamma must have full column rank, got rank {np.linalg.matrix_rank(Gamma)}")
    n = Gamma.shape[1]
    Wf = np.eye(n)
    Uf = Gamma.copy()
    K2 = -np.linalg.pinv(Gamma)
    V2 = K2.copy()
    K3 = observer_gain_for_pole(Wf, Uf, observer_pole)
    return Wf, Uf, K2, V2, K3


# ----------------------------------------------------------------------------------------------
# certificate and design objects
# ----------------------------------------------------------------------------------------------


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
    # inputs (diagonal block, xi(k+1) entry, w~(k+1) entry): w; delta (w~ -= delta); e (xi += e, w~ -= K3 e)
    inputs = [(d.mu_w * np.eye(r), None, np.zeros((r, r)))]
    if d.dbar > 0.0:
        inputs.append((d.mu_d * np.eye(r), np.zeros((N, r)), -np.eye(r)))
    if d.ebar > 0.0:
        inputs.append((d.mu_e * np.eye(N), np.eye(N), -d.K3))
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
    with_delta, with_e = d.dbar > 0.0, d.ebar > 0.0
    observer = d.Wf + d.K3 @ d.Uf
    if (_min_eig(P1) <= 0 or _min_eig(P2) <= 0 or mu_w <= 0 or (with_delta and mu_d <= 0) or (with_e and mu_e <= 0)
            or not (0 < lam < 1)):
        failures.append(
            f"Lyapunov data not positive: min eig P1 {_min_eig(P1):.3e}, min eig P2 {_min_eig(P2):.3e}, "
            f"mu_w {mu_w:.3e}, mu_d {mu_d:.3e}, mu_e {mu_e:.3e}, lam {lam:.4f}"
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
    budget = 1.0 - lam - d.wbar**2 * mu_w - (d.dbar**2 * mu_d if with_delta else 0.0) - (d.ebar**2 * mu_e if with_e else 0.0)
    if budget < -1e-9:
        failures.append(f"budget wbar^2 mu_w + dbar^2 mu_d + ebar^2 mu_e <= 1 - lam violated by {-budget:.3e}")
    V2Uf = d.V2 @ d.Uf
    P2_inv = np.linalg.inv(P2)
    margins = []
    for i in range(n):
        reach = d.wbar * np.linalg.norm(V2Uf[i]) + math.sqrt(
            max(0.0, float(d.V1[i] @ Q1 @ d.V1[i] + V2Uf[i] @ P2_inv @ V2Uf[i]))
        )
        margins.append(float(d.tau_max[i] - reach))
        if not margins[-1] > 0.0:
            failures.append(
                f"linear region of joint {i}: |V1 xi + V2 F_hat| can reach {reach:.4f} > tau_max[{i}] = {d.tau_max[i]:g}"
            )
    bound = math.sqrt(max(0.0, float(np.linalg.eigvalsh(sym(d.Cz @ Q1 @ d.Cz.T))[-1])))
    if bound > d.bound * (1.0 + 1e-6) + 1e-12:
        failures.append(f"performance bound: recomputed {bound:.6g} exceeds the reported bound {d.bound:.6g}")
    levels = []
    for row in d.initial_errors:
        xi0, wt0 = row[:N], row[N:]
        levels.append(float(xi0 @ P1 @ xi0 + wt0 @ P2 @ wt0))
        if levels[-1] > 1.0 + 1e-9:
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


@dataclass(frozen=True, eq=False)
class DobDesign(DobGains):
    """Gains of the bounded DOB controller with their invariant-ellipsoid certificate.

    All matrices in original units (rad, rad/s, N m; ``w`` in the units of the disturbance model).
    Certificate ellipsoid ``E = {xi' P1 xi + w~' P2 w~ <= 1}`` (``P1 = Q1^-1``); on ``E`` and with
    ``|w| <= wbar``, ``|delta| <= dbar`` and (when ``ebar > 0``) the unmatched part of the lumped
    disturbance ``|e| <= ebar`` the state stays in ``E``, the saturation stays in the convex hull
    of Lemma 4.2 and ``|Cz xi_e| <= bound``. Whether a run meets these hypotheses is checked by
    ``diagrams.run.certificate.check_run`` (docs/certificate.md). Arrays are read-only.
    """

    Q1: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    lam: float
    mu_w: float
    mu_d: float
    wbar: float
    dbar: float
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
            "lam": float(self.lam), "mu_w": float(self.mu_w), "mu_d": float(self.mu_d),
            "wbar": float(self.wbar), "dbar": float(self.dbar), "ebar": float(self.ebar), "mu_e": float(self.mu_e),
            "tau_max": lst(self.tau_max),
            "Cz": lst(self.Cz), "bound": float(self.bound),
            "solver": self.solver, "solve_time_s": float(self.solve_time_s), "n_solves": int(self.n_solves),
            "k3_mode": self.k3_mode,
            "solver_statuses": {status: int(count) for status, count in self.solver_statuses},
            "ellipsoid": "xi' P1 xi + w~' P2 w~ <= 1",
        }


# ----------------------------------------------------------------------------------------------
# the corrected LMI (docs/theory.md §7), in scaled coordinates
# ----------------------------------------------------------------------------------------------


@dataclass
class _Scaled:
    Phi: np.ndarray
    Gamma: np.ndarray
    Uf: np.ndarray
    Wf: np.ndarray
    Cz: np.ndarray
    Y2: list
    Y3: list
    vertices: list
    c_rows: np.ndarray       # (V2 Uf) wbar, row i -> joint i
    s: np.ndarray            # linear-region margins tau_max_i - |c_i|
    ratio_d: float           # dbar / wbar
    K3_obs: np.ndarray | None  # fixed Wf + K3 Uf, or None if joint
    initial: np.ndarray      # scaled initial errors (k, N + r)
    E: np.ndarray | None = None      # ebar S^-1: the unmatched input e = ebar e_s in xi_s(k+1); None if ebar = 0
    K3_s: np.ndarray | None = None   # fixed K3 in scaled coordinates, K3 S / wbar (None if joint)
    gamma_ref: float = 1.0           # gamma_z = gamma_ref gamma_s (the program's performance variable is O(1))


def _build_program(sc: _Scaled, lam: float, eps: float, p2_floor: float, select_gamma: float | None,
                   row_scales: dict | None = None):
    """MathematicalProgram of the corrected LMI at a fixed ``lam`` (scaled coordinates).

    ``select_gamma=None``: minimise ``gamma_s`` (stage 1). Otherwise (stage 2, the selection rule of
    docs/theory.md §7): ``gamma_s <= select_gamma`` and minimise the strictly convex
    ``sum_k weight_k x_k^2`` of the scaled decision vector (:func:`systems.lmi_program.selection_weights`,
    torque rows of ``X1``, ``X2`` divided by their linear-region margins ``row_scales``). Every LMI
    is imposed ``>= eps I`` in both stages.
    """
    N, n = sc.Gamma.shape
    r = sc.Uf.shape[1]
    with_delta = sc.ratio_d > 0.0
    with_e = sc.E is not None
    joint = sc.K3_obs is None
    p = sc.Cz.shape[0]
    layout = _program_layout(sc)
    I_n = np.eye(n)

    def assemble(v: dict) -> list[np.ndarray]:
        Q1, P2, X1, X2 = v["Q1"], v["P2"], v["X1"], v["X2"]

        def shift(size: int) -> np.ndarray:
            return eps * np.eye(size)

        Aw = P2 @ sc.Wf + v["X3"] @ sc.Uf if joint else P2 @ sc.K3_obs
        mats = []
        # inputs: w, delta (w~_s(k+1) -= (dbar / wbar) delta_s), e (xi_s += E e_s, w~_s -= K3_s E e_s)
        inputs = [(v["mu_w"] * np.eye(r), None, np.zeros((r, r)))]
        if with_delta:
            inputs.append((v["mu_d"] * np.eye(r), np.zeros((N, r)), -sc.ratio_d * P2))
        if with_e:
            inputs.append((v["mu_e"] * np.eye(N), sc.E, -(v["X3"] if joint else P2 @ sc.K3_s) @ sc.E))
        for Dl, Y2, Y3 in zip(sc.vertices, sc.Y2, sc.Y3):
            Dm = I_n - Dl
            A1 = sc.Phi @ Q1 + sc.Gamma @ Dl @ X1 + sc.Gamma @ Dm @ X2
            columns = [(lam * Q1, A1, np.zeros((r, N))), (lam * P2, Y2, Aw)]
            columns += [(block, Y3 if xi_entry is None else xi_entry, w_entry) for block, xi_entry, w_entry in inputs]
            M = vertex_lmi(columns, Q1, P2)
            mats.append(M - shift(M.shape[-1]))
        # linear region of the saturation lemma, divided by its margin s_i (Lemma 4.2, eq. 54)
        for i in range(n):
            row_x = X2[..., i:i + 1, :] / sc.s[i]
            row_w = sc.c_rows[i:i + 1, :] / sc.s[i]
            M = block([
                [np.ones((1, 1)), row_x, row_w],
                [transpose(row_x), Q1, np.zeros((N, r))],
                [row_w.T, np.zeros((r, N)), P2],
            ])
            mats.append(M - shift(M.shape[-1]))
        # performance: Cz Q1 Cz' <= gamma_ref gamma_s I (Cz_s carries 1 / sqrt(gamma_ref))
        M = v["gamma"] * np.eye(p) - sc.Cz @ Q1 @ sc.Cz.T
        mats.append(M - shift(p))
        # Q1 > 0, P2 >= floor
        mats.append(Q1 - shift(N))
        mats.append(P2 - p2_floor * np.eye(r))
        # initial errors in the ellipsoid: [[1 - w0' P2 w0, xi0'], [xi0, Q1]] >= 0
        for row in sc.initial:
            xi0, w0 = row[:N, None], row[N:, None]
            mats.append(block([[1.0 - w0.T @ P2 @ w0, xi0.T], [xi0, Q1]]))
        return mats

    prog, x = lmi_program(layout, assemble, keep_constant=False)
    _add_budget_and_cost(prog, x, layout, lam, eps, select_gamma, row_scales)
    return prog, x, layout


def _program_layout(sc: _Scaled) -> Layout:
    """The packed decision vector of the corrected LMI: Q1, P2, X1, X2 (X3 for a joint observer),
    the budget multipliers mu_w (mu_d with a mismatch bound, mu_e with the unmatched input), gamma."""
    N, n = sc.Gamma.shape
    r = sc.Uf.shape[1]
    layout = Layout()
    layout.add_sym("Q1", N)
    layout.add_sym("P2", r)
    layout.add_full("X1", n, N)
    layout.add_full("X2", n, N)
    if sc.K3_obs is None:
        layout.add_full("X3", r, N)
    layout.add_scalar("mu_w")
    if sc.ratio_d > 0.0:
        layout.add_scalar("mu_d")
    if sc.E is not None:
        layout.add_scalar("mu_e")
    layout.add_scalar("gamma")
    return layout


def _add_budget_and_cost(prog, x, layout: Layout, lam: float, eps: float, select_gamma: float | None,
                         row_scales: dict | None) -> None:
    """The budget sum(mu) <= 1 - lam (strict by eps like every LMI: the solver meets a constraint
    to ~1e-8 only), and the cost of the stage: min gamma_s, or the selection at gamma_s <= select_gamma."""
    budget_vars = [x[layout.index(name)] for name in ("mu_w", "mu_d", "mu_e") if name in layout.entries]
    prog.AddLinearConstraint(np.ones((1, len(budget_vars))), [-np.inf], [1.0 - lam - eps], budget_vars)
    prog.AddBoundingBoxConstraint(eps, np.inf, budget_vars)
    i_gamma = layout.index("gamma")
    if select_gamma is None:
        prog.AddLinearCost([1.0], 0.0, [x[i_gamma]])
    else:
        prog.AddBoundingBoxConstraint(-np.inf, select_gamma, x[i_gamma])
        # min |W^1/2 x| as a second-order cone (same minimiser as |W^1/2 x|^2; Clarabel solves the
        # cone form to its tolerance, the quadratic-cost form stops at "AlmostSolved" here)
        weights = selection_weights(layout, row_scales)
        prog.AddL2NormCostUsingConicConstraint(np.diag(np.sqrt(weights)), np.zeros(layout.size), x)


STEP_FRACTIONS = (0.95, 0.9, 0.8)   # Clarabel's max_step_fraction (default 0.99), tried in turn


def clarabel_options(solver, step_fraction: float, extra: dict | None = None):
    """Drake ``SolverOptions``: Clarabel's interior-point step limited to ``step_fraction`` of the
    distance to the boundary (its tolerances stay at their defaults, 1e-8) plus ``extra`` options;
    other solvers get only ``extra``."""
    from pydrake.solvers import ClarabelSolver, SolverOptions

    options = SolverOptions()
    if solver.solver_id() == ClarabelSolver.id():
        options.SetOption(solver.solver_id(), "max_step_fraction", float(step_fraction))
    for name, value in (extra or {}).items():
        options.SetOption(solver.solver_id(), name, value)
    return options


def _fully_solved(result) -> bool:
    """Success, and for Clarabel its own status ``Solved`` (Drake also reports its ``AlmostSolved``,
    met only to the reduced tolerances ~5e-5, as success)."""
    if not result.is_success():
        return False
    status = getattr(result.get_solver_details(), "status", "Solved")
    return not isinstance(status, str) or status == "Solved"


def solve_accurately(solver, prog, extra: dict | None = None):
    """Solve ``prog`` with Clarabel's step fraction 0.95, else 0.9, else 0.8 (:data:`STEP_FRACTIONS`)
    until Clarabel reports ``Solved``: at its default 0.99 the selection program of docs/theory.md §7
    ends ``AlmostSolved`` for some data, and its point then reproduces only to ~1e-3. Returns the
    first fully solved result, else the last successful one, else the last result.

    A first try that ends with Clarabel's ``PrimalInfeasible`` (a certificate of infeasibility met to
    its full tolerances, not ``AlmostPrimalInfeasible``) is returned at once: a shorter step does not
    make the program feasible (Monte-Carlo seeds 0-2: 21 such first tries, none of whose retries at
    0.9 and 0.8 succeeded; the retries were ~5 % of a row's CPU)."""
    best = None
    for fraction in STEP_FRACTIONS:
        result = solver.Solve(prog, None, clarabel_options(solver, fraction, extra))
        if _fully_solved(result):
            return result
        if result.is_success() or best is None:
            best = result
        if fraction == STEP_FRACTIONS[0] and _certified_infeasible(result):
            return result
    return best


def _certified_infeasible(result) -> bool:
    """Clarabel's own status ``PrimalInfeasible`` (its infeasibility certificate at full accuracy)."""
    return not result.is_success() and getattr(result.get_solver_details(), "status", None) == "PrimalInfeasible"


def _solve_once(sc: _Scaled, lam: float, eps: float, p2_floor: float, solver, select_gamma: float | None = None,
                row_scales: dict | None = None):
    """One solve of :func:`_build_program`; (unpacked solution or None, solver status)."""
    prog, x, layout = _build_program(sc, lam, eps, p2_floor, select_gamma, row_scales)
    result = solve_accurately(solver, prog)
    status = result.get_solution_result()
    if not result.is_success():
        return None, status
    values = layout.unpack(np.asarray(result.GetSolution(x), dtype=float))
    if not np.all(np.isfinite(result.GetSolution(x))):
        return None, status
    return values, status


def _state_scale(Gamma: np.ndarray, state_scale) -> np.ndarray:
    N, n = Gamma.shape
    if state_scale is None or (isinstance(state_scale, str) and state_scale == "auto"):
        if N != 2 * n:
            return np.ones(N)
        pos = np.linalg.norm(Gamma[:n])
        vel = np.linalg.norm(Gamma[n:])
        ratio = vel / pos if pos > 0 and vel > 0 else 1.0
        return np.concatenate([np.ones(n), np.full(n, ratio)])
    scale = _as_vector("state_scale", state_scale, N)
    require_positive("state_scale", scale)
    return scale


def _model_matrices(Phi, Gamma, Wf, Uf, K2, V2) -> tuple[np.ndarray, ...]:
    """Validated (Phi (N, N), Gamma (N, n), Wf (r, r), Uf (N, r), K2 (n, N), V2 (n, N))."""
    Phi = require_square("Phi", Phi)
    N = Phi.shape[0]
    Gamma = _matrix("Gamma", Gamma, rows=N, why=f"{N} rows like Phi")
    n = Gamma.shape[1]
    Wf = require_square("Wf", Wf)
    Uf = _matrix("Uf", Uf, rows=N, cols=Wf.shape[0], why="rows like Phi, columns like Wf")
    K2 = _matrix("K2", K2, rows=n, cols=N, why="n x 2n: Gamma columns x Phi size")
    V2 = _matrix("V2", V2, rows=n, cols=N, why="n x 2n: Gamma columns x Phi size")
    return Phi, Gamma, Wf, Uf, K2, V2


@dataclass(frozen=True)
class _Problem:
    """Validated data of one design, in original units (see :func:`design_dob_gains`)."""

    Phi: np.ndarray
    Gamma: np.ndarray
    Wf: np.ndarray
    Uf: np.ndarray
    K2: np.ndarray
    V2: np.ndarray
    tau_max: np.ndarray
    wbar: float
    dbar: float
    Cz: np.ndarray
    k3_mode: str                  # "pole" | "fixed" | "joint"
    K3_fixed: np.ndarray | None
    initial: np.ndarray           # rows [xi_e(0), w~(0)], (k, N + r)
    ebar: float                   # bound on |e|, the unmatched part of F (0: not modelled)
    margins: np.ndarray           # s_i = tau_max_i - wbar |(V2 Uf)_i|: room left for V1 xi (N m)


def _bounds(Wf: np.ndarray, wbar, dbar) -> tuple[float, float]:
    """Validated (wbar > 0, dbar >= 0); ``dbar=None`` only for a Schur exosystem (then 0)."""
    if np.ndim(wbar) != 0:
        raise ValueError("wbar must be a positive scalar (bound on |w|)")
    wbar = float(require_positive("wbar", wbar))
    if dbar is None:
        # An exosystem that is not Schur (e.g. the default Wf = I) only models a real disturbance
        # up to a mismatch delta(k); its bound has to be stated, not assumed zero.
        if spectral_radius(Wf) >= 1.0:
            raise ValueError(
                f"dbar: the disturbance exosystem Wf is not Schur (spectral radius {spectral_radius(Wf):.4g} >= 1), "
                "so an explicit bound dbar >= 0 on the exosystem mismatch |w(k+1) - Wf w(k)| is required")
        dbar = 0.0
    if np.ndim(dbar) != 0:
        raise ValueError("dbar must be a non-negative scalar (bound on |delta|)")
    return wbar, float(require_nonnegative("dbar", dbar))


def _observer_gain(K3, Wf, Uf, observer_pole, r: int, N: int) -> tuple[str, np.ndarray | None]:
    """(mode, fixed K3 or None): ``"joint"`` (designed), ``"pole"`` (pole placement) or ``"fixed"``."""
    if isinstance(K3, str):
        require_choice("K3", K3, ["joint"])
        return "joint", None
    if K3 is None:
        mode, K3_fixed = "pole", observer_gain_for_pole(Wf, Uf, observer_pole)
    else:
        mode, K3_fixed = "fixed", _matrix("K3", K3, rows=r, cols=N, why="rows like Wf, columns like Phi")
    radius = spectral_radius(Wf + K3_fixed @ Uf)
    if radius >= 1.0:
        raise LmiInfeasibleError(
            f"K3: the observer error dynamics Wf + K3 Uf have spectral radius {radius:.4f} >= 1 (eq. 57), "
            "no certificate can exist")
    return mode, K3_fixed


def _initial_rows(initial_errors, N: int, r: int) -> np.ndarray:
    """``initial_errors`` as rows [xi_e(0), w~(0)] of width N + r (w~(0) = 0 when only xi_e(0) is given)."""
    if initial_errors is None:
        return np.zeros((0, N + r))
    initial = np.atleast_2d(require_finite("initial_errors", initial_errors))
    if initial.ndim != 2 or initial.shape[1] not in (N, N + r):
        raise ValueError(f"initial_errors must have rows of width {N} or {N + r}, got shape {initial.shape}")
    if initial.shape[1] == N:
        initial = np.hstack([initial, np.zeros((initial.shape[0], r))])
    return initial


def _problem(Phi, Gamma, Wf, Uf, K2, V2, tau_max, wbar, dbar, Cz, K3, observer_pole, initial_errors,
             ebar: float = 0.0) -> _Problem:
    """Validate every input of :func:`design_dob_gains` (``ValueError`` naming the parameter)."""
    Phi, Gamma, Wf, Uf, K2, V2 = _model_matrices(Phi, Gamma, Wf, Uf, K2, V2)
    N, n = Gamma.shape
    r = Wf.shape[0]
    tau_max = _as_vector("tau_max", tau_max, n)
    if not np.all(tau_max > 0):
        raise ValueError(f"tau_max must be > 0 (N m, per joint), got {tau_max}")
    wbar, dbar = _bounds(Wf, wbar, dbar)
    if Cz is None:
        if N != 2 * n:
            raise ValueError(f"Cz must be given when the state dimension {N} is not 2 n = {2 * n}")
        Cz = np.hstack([np.eye(n), np.zeros((n, N - n))])
    Cz = _matrix("Cz", Cz, cols=N, why=f"{N} columns like Phi")
    if np.linalg.matrix_rank(Gamma) < n:
        raise ValueError(f"Gamma must have full column rank {n}, got rank {np.linalg.matrix_rank(Gamma)}")
    k3_mode, K3_fixed = _observer_gain(K3, Wf, Uf, observer_pole, r, N)
    # linear-region margins: w enters the saturation argument through F_hat
    reach = wbar * np.linalg.norm(V2 @ Uf, axis=1)
    margins = tau_max - reach
    if np.any(margins <= 0):
        bad = int(np.argmin(margins))
        raise LmiInfeasibleError(
            f"tau_max[{bad}] = {tau_max[bad]:g} N m is not larger than wbar * |(V2 Uf)_{bad}| = "
            f"{reach[bad]:g} N m: the disturbance feed-forward alone can saturate "
            f"joint {bad} (increase tau_max or decrease wbar)"
        )
    return _Problem(Phi=Phi, Gamma=Gamma, Wf=Wf, Uf=Uf, K2=K2, V2=V2, tau_max=tau_max, wbar=wbar, dbar=dbar,
                    Cz=Cz, k3_mode=k3_mode, K3_fixed=K3_fixed, initial=_initial_rows(initial_errors, N, r),
                    ebar=float(require_nonnegative("ebar", ebar)) if np.ndim(ebar) == 0 else _scalar_error("ebar"),
                    margins=margins)


def _scalar_error(name: str):
    raise ValueError(f"{name} must be a non-negative scalar")


def _scaled(problem: _Problem, scale: np.ndarray, gamma_ref: float = 1.0) -> _Scaled:
    """The program's data in scaled coordinates xi = S xi_s, w = wbar w_s, w~ = wbar w~_s, delta = dbar delta_s,
    gamma_z = gamma_ref gamma_s (``scale`` (N,) the diagonal of S)."""
    p = problem
    N, n = p.Gamma.shape
    S, S_inv = np.diag(scale), np.diag(1.0 / scale)
    vertices = saturation_vertices(n)
    I_n = np.eye(n)
    Gamma_s = S_inv @ p.Gamma
    Uf_s = S_inv @ p.Uf * p.wbar
    Y2s = [Gamma_s @ ((Dl @ p.K2 + (I_n - Dl) @ p.V2) @ p.Uf) * p.wbar for Dl in vertices]
    initial = p.initial
    return _Scaled(
        Phi=S_inv @ p.Phi @ S, Gamma=Gamma_s, Uf=Uf_s, Wf=p.Wf, Cz=p.Cz @ S / math.sqrt(gamma_ref), Y2=Y2s, Y3=[Y2 + Uf_s for Y2 in Y2s],
        vertices=vertices, c_rows=p.V2 @ p.Uf * p.wbar, s=p.margins, ratio_d=p.dbar / p.wbar,
        K3_obs=None if p.K3_fixed is None else p.Wf + p.K3_fixed @ p.Uf,
        initial=np.hstack([initial[:, :N] / scale, initial[:, N:] / p.wbar]) if len(initial) else initial,
        E=p.ebar * S_inv if p.ebar > 0 else None,
        K3_s=None if p.K3_fixed is None else p.K3_fixed @ S / p.wbar, gamma_ref=float(gamma_ref),
    )


@contextlib.contextmanager
def _solver_log_quiet():
    """Hold drake's Python logger at WARNING while solving.

    Clarabel reports ``NumericalError`` (at INFO) on some solves of the line search -- typically a
    decay rate ``lam`` where the LMI is (nearly) infeasible; those solves only steer the search and
    are counted in :attr:`DobDesign.solver_statuses`; the certificate is the numpy check."""
    logger = logging.getLogger("drake")
    level = logger.level
    logger.setLevel(max(level, logging.WARNING))
    try:
        yield
    finally:
        logger.setLevel(level)


class _LamSearch:
    """Stage-1 solves (minimise gamma_z) of the corrected LMI at fixed decay rates ``lam``, in the
    current scaled coordinates, cached; every (lam, sqrt(gamma_z)) and solver status recorded."""

    def __init__(self, problem: _Problem, scale: np.ndarray, eps: float, p2_floor: float, solver):
        self.problem, self.eps, self.p2_floor, self.solver = problem, eps, p2_floor, solver
        self.history: list[tuple[float, float]] = []
        self.statuses: list[str] = []
        self.use(scale, 1.0)

    def use(self, scale: np.ndarray, gamma_ref: float) -> None:
        """Solve from now on in the coordinates ``xi = diag(scale) xi_s``, ``gamma_z = gamma_ref gamma_s``."""
        self.scale, self.sc = np.asarray(scale, dtype=float), _scaled(self.problem, scale, gamma_ref)
        self.cache: dict[float, tuple] = {}

    def solve(self, lam: float, select_gamma: float | None = None, row_scales: dict | None = None):
        """One solve (uncached); returns (solution dict in the current coordinates or None, status)."""
        with _solver_log_quiet():
            sol, status = _solve_once(self.sc, lam, self.eps, self.p2_floor, self.solver, select_gamma, row_scales)
        self.statuses.append(str(status))
        return sol, status

    def gamma(self, lam: float) -> float:
        """Optimal gamma_z at ``lam`` in original units (inf when infeasible), cached per coordinates."""
        if lam in self.cache:
            return self.cache[lam][0]
        sol, status = self.solve(lam)
        gamma = sol["gamma"] * self.sc.gamma_ref if sol is not None and sol["gamma"] > 0 else math.inf
        self.cache[lam] = (gamma, sol, status)
        self.history.append((lam, math.sqrt(gamma) if math.isfinite(gamma) else math.inf))
        return gamma


REFERENCE_EPS = 1e-9   # strictness of the reference solve, in the unscaled coordinates (Q1 ~ bound^2)


def _reference_gamma(problem: _Problem, search: _LamSearch, lam, lam_grid, solver_name: str) -> float:
    """Optimal gamma_z of one stage-1 solve (the fixed ``lam``, else the grid point nearest 0.8 that
    is feasible) at strictness :data:`REFERENCE_EPS`: a value of the program, unique, used only to
    scale the coordinates of the next solves."""
    trials = [lam] if lam is not None else sorted({float(v) for v in lam_grid}, key=lambda v: abs(v - 0.8))
    trials += [v for v in (0.05, 0.99) if v not in trials]
    eps, search.eps = search.eps, REFERENCE_EPS
    try:
        for trial in trials:
            gamma = search.gamma(trial)
            if math.isfinite(gamma):
                return gamma
    finally:
        search.eps = eps
    raise LmiInfeasibleError(_infeasible_message(problem, trials, search.statuses, solver_name))


def _infeasible_message(problem: _Problem, lams, statuses, solver_name: str) -> str:
    return (f"corrected DOB LMI (docs/theory.md §7) infeasible for every lam tried {sorted(round(v, 4) for v in lams)} "
            f"with tau_max = {problem.tau_max}, wbar = {problem.wbar:g}, dbar = {problem.dbar:g} "
            f"(solver {solver_name}: {', '.join(sorted(set(statuses)))}); reduce wbar/dbar or raise tau_max")


def _choose_lam(search: _LamSearch, lam, lam_grid, lam_tolerance: float) -> float | None:
    """The fixed ``lam``, or :func:`systems.lmi_program.refined_lam` on ``lam_grid`` (then on the grid
    with 0.05 and 0.99 added when no grid point is feasible)."""
    if lam is not None:
        return lam
    best = refined_lam(search.gamma, lam_grid, lam_tolerance)
    if best is None:
        best = refined_lam(search.gamma, sorted(set(lam_grid) | {0.05, 0.99}), lam_tolerance)
    return best


def _recover_design(problem: _Problem, sol: dict, lam: float, scale: np.ndarray, solver_name: str,
                    search: _LamSearch, n_solves: int, start: float) -> DobDesign:
    """Gains and Lyapunov data in original units from a scaled solution (linear solves, no explicit
    inverses of the solver's matrices), verified with numpy."""
    p = problem
    wbar, dbar = p.wbar, p.dbar
    S, S_inv = np.diag(scale), np.diag(1.0 / scale)
    Q1s, P2s = sol["Q1"], sol["P2"]
    K1 = np.linalg.solve(Q1s, sol["X1"].T).T @ S_inv
    V1 = np.linalg.solve(Q1s, sol["X2"].T).T @ S_inv
    K3 = wbar * np.linalg.solve(P2s, sol["X3"]) @ S_inv if p.K3_fixed is None else p.K3_fixed
    Q1 = S @ Q1s @ S
    P1 = sym(np.linalg.inv(Q1))
    P2 = sym(P2s) / wbar**2
    mu_w = sol["mu_w"] / wbar**2
    mu_d = sol.get("mu_d", 0.0) / dbar**2 if dbar > 0 else 0.0
    mu_e = sol.get("mu_e", 0.0) / p.ebar**2 if p.ebar > 0 else 0.0
    bound = math.sqrt(max(0.0, float(np.linalg.eigvalsh(sym(p.Cz @ Q1 @ p.Cz.T))[-1])))
    counts: dict[str, int] = {}
    for status in search.statuses:
        counts[status] = counts.get(status, 0) + 1
    design = DobDesign(
        K1=_frozen(K1), K2=_frozen(p.K2), K3=_frozen(K3), V1=_frozen(V1), V2=_frozen(p.V2),
        Wf=_frozen(p.Wf), Uf=_frozen(p.Uf), Phi=_frozen(p.Phi), Gamma=_frozen(p.Gamma),
        Q1=_frozen(sym(Q1)), P1=_frozen(P1), P2=_frozen(P2),
        lam=float(lam), mu_w=float(mu_w), mu_d=float(mu_d), wbar=wbar, dbar=dbar,
        tau_max=_frozen(p.tau_max), Cz=_frozen(p.Cz), bound=bound, solver=solver_name,
        solve_time_s=time.perf_counter() - start, n_solves=n_solves, k3_mode=p.k3_mode,
        state_scale=_frozen(scale), initial_errors=_frozen(p.initial), lam_history=tuple(search.history),
        ebar=p.ebar, mu_e=float(mu_e), solver_statuses=tuple(sorted(counts.items())),
    )
    certificate = design.verify()
    object.__setattr__(design, "certificate", certificate)
    object.__setattr__(design, "solve_time_s", time.perf_counter() - start)
    return design


def design_dob_gains(
    Phi,
    Gamma,
    Wf,
    Uf,
    K2,
    V2,
    tau_max,
    wbar,
    dbar,
    Cz=None,
    solver: str = "clarabel",
    K3=None,
    observer_pole: float = 0.5,
    initial_errors=None,
    lam=None,
    lam_grid: Sequence[float] = (0.2, 0.4, 0.6, 0.8, 0.9, 0.95),
    lam_tolerance: float = 0.02,
    state_scale="auto",
    eps: float = 1e-6,
    p2_floor: float = 1e-6,
    polish_slack: float = 1e-3,
    rescale: bool = True,
    ebar: float = 0.0,
) -> DobDesign:
    """Design ``K1, V1`` (and ``K3`` if ``K3='joint'``) from the corrected LMI of docs/theory.md §7.

    Parameters: the nominal model ``Phi`` (N, N), ``Gamma`` (N, n); the disturbance model ``Wf`` (r, r),
    ``Uf`` (N, r) and the fixed feed-forward gains ``K2``, ``V2`` (n, N) (see
    :func:`default_disturbance_model`); ``tau_max`` (> 0, scalar or per joint, N m); ``wbar`` (> 0,
    bound on ``|w|``), ``dbar`` (>= 0, bound on the exosystem mismatch ``|delta|``; 0 drops that row);
    ``ebar`` (>= 0, bound on the 2-norm of ``e = F - Gamma pinv(Gamma) F``, the part of the lumped
    disturbance outside ``range(Uf)`` for ``Uf = Gamma``, state units; it enters
    ``xi(k+1) += e``, ``w~(k+1) -= K3 e`` as a third bounded input; 0 drops it);
    ``Cz`` (p, N), default ``[I_n, 0]`` (position error); ``K3``: ``None`` -> pole placement
    ``Wf + K3 Uf = observer_pole I``, an (r, N) array -> fixed, ``"joint"`` -> designed with the LMI
    (``X3 = P2 K3``); ``initial_errors``: rows ``[xi_e(0), w~(0)]`` (width N + r) or ``xi_e(0)``
    (width N, ``w~(0) = 0``) that must lie in the certificate ellipsoid; ``lam``: fix the decay rate
    instead of the parabolic rule (:func:`systems.lmi_program.refined_lam` on the coarse ``lam_grid``
    with stencil half-width ``lam_tolerance``); ``state_scale``: the diagonal S0 of the coordinates
    (``"auto"``: positions 1, velocities |Gamma_v| / |Gamma_q|); ``rescale``: multiply it by the
    square root of one optimal value of gamma_z (module docstring); ``polish_slack`` (> 0): the
    selection keeps ``gamma_z <= (1 + polish_slack) gamma*`` (the bound rises by at most half of it);
    ``eps``: strictness of every LMI and of the budget in the scaled units; ``p2_floor``: ``P2 >= p2_floor I`` (scaled).

    Returns a verified :class:`DobDesign`. Raises ``ValueError`` naming a bad parameter,
    :class:`LmiInfeasibleError` when no ``lam`` gives a feasible LMI, :class:`CertificateError` when
    the solver's answer does not pass the numpy check.
    """
    start = time.perf_counter()
    problem = _problem(Phi, Gamma, Wf, Uf, K2, V2, tau_max, wbar, dbar, Cz, K3, observer_pole, initial_errors, ebar)
    solver_name, lam = _check_search_options(solver, lam, lam_grid, lam_tolerance, eps, p2_floor, polish_slack)
    solver_obj = _make_solver(solver_name)
    # 1. coordinates from the data (positions vs velocities), times sqrt of one optimal value
    scale = _state_scale(problem.Gamma, state_scale)
    search = _LamSearch(problem, scale, eps, p2_floor, solver_obj)
    if rescale:
        gamma_ref = _reference_gamma(problem, search, lam, lam_grid, solver_name)
        search.use(scale * math.sqrt(gamma_ref), gamma_ref)
    # 2. the decay rate: given, or the deterministic parabolic rule; its optimal gamma_z
    best_lam = _choose_lam(search, lam, lam_grid, lam_tolerance)
    gamma_best = search.gamma(best_lam) if best_lam is not None else math.inf
    if not math.isfinite(gamma_best):
        raise LmiInfeasibleError(_infeasible_message(problem, list(search.cache) or [lam], search.statuses,
                                                     solver_name))
    fallback = (search.cache[best_lam][1], search.scale)
    # 3. selection: gamma_z <= (1 + polish_slack) gamma*, min of the strictly convex weighted |x|^2,
    #    in coordinates scaled by sqrt(gamma*) (a value: unique, continuous in the data)
    search.use(scale * math.sqrt(gamma_best), gamma_best)
    selected, _ = search.solve(best_lam, select_gamma=1.0 + polish_slack,
                               row_scales={"X1": problem.margins, "X2": problem.margins})
    sol, sol_scale = (selected, search.scale) if selected is not None else fallback
    # 4. gains in original units, verified with numpy
    return _recover_design(problem, sol, best_lam, sol_scale, solver_name, search, len(search.statuses), start)


def _check_search_options(solver, lam, lam_grid, lam_tolerance, eps, p2_floor, polish_slack) -> tuple[str, float | None]:
    """The solver name and ``lam`` (None: the parabolic rule) of :func:`design_dob_gains`, checked by name."""
    solver_name = require_choice("solver", solver, SOLVERS)
    if lam is not None:
        lam = require_in_interval("lam", lam, 0.0, 1.0)
    for value in lam_grid:
        require_in_interval("lam_grid", value, 0.0, 1.0)
    require_positive("lam_tolerance", lam_tolerance)
    require_nonnegative("eps", eps)
    require_positive("p2_floor", p2_floor)
    require_positive("polish_slack", polish_slack)
    return solver_name, lam


# ----------------------------------------------------------------------------------------------
# Theorem 5.1 as printed (eq. 68)
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Theorem51Result:
    """Outcome of the paper's LMI ``S4 < 0`` (eq. 68) as printed."""

    feasible: bool
    solution_result: str      # the solver's status, e.g. "SolutionResult.kInfeasibleConstraints"
    solver: str
    eps: float                # S4 <= -eps I was imposed (strict inequality)
    n_vertices: int
    zero_block_size: int      # size of the (3, 3) zero block of S4
    explanation: str
    solve_time_s: float


def theorem_5_1(Phi, Gamma, Wf, Uf, K2, V2, eps: float = 1e-6, solver: str = "clarabel") -> Theorem51Result:
    """Solve the paper's condition ``S4 < 0`` (eq. 68) exactly as printed, for all ``2^n`` vertices.

    Variables ``Q1 > 0`` (N, N), ``P2 > 0`` (r, r), ``X1``, ``X2`` (n, N), ``X3`` (r, N); data the
    fixed ``K2``, ``V2`` as in the paper. Block rows of ``S4`` (``*`` = transposes):

        [ -Q1   *       *    *    *   ]
        [  0   -P2      *    *    *   ]
        [  0    0       0    *    *   ]     <- the (3, 3) block is the zero matrix
        [  T1   Y2      Y3  -Q1   *   ]
        [  0  P2Wf+X3Uf 0    0   -P2  ]

    with ``T1 = Phi Q1 + Gamma Dl X1 + Gamma Dl- X2``. ``S4 <= -eps I`` is imposed; since the
    (3, 3) block is 0 this is infeasible for any data (erratum E7). Returns the solver's verdict
    (``feasible`` False on the paper's data), never raises on infeasibility.
    """
    start = time.perf_counter()
    Phi, Gamma, Wf, Uf, K2, V2 = _model_matrices(Phi, Gamma, Wf, Uf, K2, V2)
    N, n = Gamma.shape
    r = Wf.shape[0]
    eps = float(require_positive("eps", eps))
    solver_name = require_choice("solver", solver, SOLVERS)
    layout = Layout()
    layout.add_sym("Q1", N)
    layout.add_sym("P2", r)
    layout.add_full("X1", n, N)
    layout.add_full("X2", n, N)
    layout.add_full("X3", r, N)
    vertices = saturation_vertices(n)
    I_n = np.eye(n)

    def assemble(v: dict) -> list[np.ndarray]:
        Q1, P2, X1, X2, X3 = v["Q1"], v["P2"], v["X1"], v["X2"], v["X3"]
        mats = []
        for Dl in vertices:
            Dm = I_n - Dl
            T1 = Phi @ Q1 + Gamma @ Dl @ X1 + Gamma @ Dm @ X2
            Y2 = Gamma @ (Dl @ K2 + Dm @ V2) @ Uf
            Y3 = Y2 + Uf
            Aw = P2 @ Wf + X3 @ Uf
            zNr, zrN, zrr = np.zeros((N, r)), np.zeros((r, N)), np.zeros((r, r))
            S4 = block([
                [-Q1, zNr, zNr, transpose(T1), zNr],
                [zrN, -P2, zrr, Y2.T, transpose(Aw)],
                [zrN, zrr, zrr, Y3.T, zrr],
                [T1, Y2, Y3, -Q1, zNr],
                [zrN, Aw, zrr, zrN, -P2],
            ])
            mats.append(-S4 - eps * np.eye(S4.shape[-1]))     # -S4 - eps I >= 0  <=>  S4 <= -eps I
        mats.append(Q1 - eps * np.eye(N))
        mats.append(P2 - eps * np.eye(r))
        return mats

    prog, x = lmi_program(layout, assemble, keep_constant=True)
    result = _make_solver(solver_name).Solve(prog)
    status = result.get_solution_result()
    feasible = bool(result.is_success())
    if feasible:
        # never trust the status alone: check S4 < 0 at the returned point with numpy
        values = layout.unpack(np.asarray(result.GetSolution(x), dtype=float))
        worst = max(float(np.linalg.eigvalsh(sym(-M))[-1]) for M in assemble(values))
        feasible = worst < 0.0
    return Theorem51Result(
        feasible=feasible,
        solution_result=str(status),
        solver=solver_name,
        eps=eps,
        n_vertices=len(vertices),
        zero_block_size=r,
        explanation=(
            "S4 (eq. 68) has a zero (3,3) block of size "
            f"{r}, so S4 < 0 cannot hold for any data (E7); the corrected design is design_dob_gains"
            if not feasible
            else "solver returned a point satisfying S4 < 0 (unexpected: the (3,3) block is zero)"
        ),
        solve_time_s=time.perf_counter() - start,
    )
