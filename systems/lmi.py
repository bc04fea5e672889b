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
scaled decision vector (unique). Every LMI but the initial errors' and the budget are strict by
``eps``; Clarabel runs at :data:`CLARABEL_TOL` until it reports ``Solved`` (:func:`solve_accurately`).
Each LMI is written once as a function of the named decision matrices (:func:`vertex_lmi` and
``systems.lmi_assembly._build_program``); its Drake coefficient matrices come
from one stacked evaluation at every probe (:mod:`systems.lmi_program`).

Never trust a solver's status for a certificate: SCS has been seen to report success on violated
LMIs (min eigenvalue -70). The status only steers the design (which solves count); the certificate is
the numpy check.

This module is the public entry and holds the design itself (the lam search, the selection, the
recovery to original units); the concerns it builds on have their own modules, whose public names it
re-exports: the certificate and its numpy check (``systems.lmi_certificate``), the validated data and
scaled coordinates (``systems.lmi_problem``), the program (``systems.lmi_assembly``), the solve
(``systems.lmi_solve``), Theorem 5.1 as printed (``systems.lmi_theorem``) and the spectral radius
(``systems.linalg``).
"""
from __future__ import annotations

import dataclasses
import math
import time
from typing import Sequence

import numpy as np

from systems.linalg import spectral_radius
from systems.lmi_assembly import _solve_once
from systems.lmi_bounds import describe
from systems.lmi_certificate import (
    Certificate,
    CertificateError,
    DobDesign,
    LmiInfeasibleError,
    performance_bound,
    saturation_vertices,
    vertex_lmi,
)
from systems.lmi_problem import (
    _Problem,
    _problem,
    _scaled,
    _state_scale,
    default_disturbance_model,
    observer_gain_for_pole,
)
from systems.lmi_program import refined_lam, sym
from systems.lmi_solve import (
    CLARABEL_TOL,
    SOLVERS,
    STEP_FRACTIONS,
    _make_solver,
    noting_solver,
    clarabel_options,
    solve_accurately,
)
from systems.lmi_theorem import Theorem51Result, theorem_5_1
from systems.validation import require_choice, require_in_interval, require_nonnegative, require_positive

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
    "STEP_FRACTIONS",
    "CLARABEL_TOL",
    "clarabel_options",
    "solve_accurately",
    "spectral_radius",
    "vertex_lmi",
]


def _frozen(array: np.ndarray) -> np.ndarray:
    out = np.array(array, dtype=float, copy=True)
    out.flags.writeable = False
    return out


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

    def solve(self, lam: float, select_gamma: float | None = None, row_scales: dict | None = None,
              value_only: bool = False):
        """One solve (uncached); returns (solution dict in the current coordinates or None, status)."""
        sol, status = _solve_once(self.sc, lam, self.eps, self.p2_floor, self.solver, select_gamma, row_scales,
                                  value_only)
        self.statuses.append(str(status))
        return sol, status

    def gamma(self, lam: float, value_only: bool = False) -> float:
        """Optimal gamma_z at ``lam`` in original units (inf when infeasible), cached per coordinates.
        ``value_only``: a value of the decay-rate search (no retry of an ``AlmostSolved`` first try,
        :func:`systems.lmi_solve.solve_accurately`); an entry so cached is solved again, accurately,
        when a caller wants the point (``value_only`` False)."""
        if lam in self.cache and (value_only or not self.cache[lam][3]):
            return self.cache[lam][0]
        again = lam in self.cache
        sol, status = self.solve(lam, value_only=value_only)
        gamma = sol["gamma"] * self.sc.gamma_ref if sol is not None and sol["gamma"] > 0 else math.inf
        self.cache[lam] = (gamma, sol, status, value_only)
        if not again:
            self.history.append((lam, math.sqrt(gamma) if math.isfinite(gamma) else math.inf))
        return gamma

    def value(self, lam: float) -> float:
        """:meth:`gamma` for the decay-rate search, which reads only the value (``value_only``)."""
        return self.gamma(lam, value_only=True)


REFERENCE_EPS = 1e-9   # strictness of the reference solve, in the unscaled coordinates (Q1 ~ bound^2)


def _reference_gamma(problem: _Problem, search: _LamSearch, lam, lam_grid, solver_name: str) -> float:
    """Optimal gamma_z of one stage-1 solve (the fixed ``lam``, else the grid point nearest 0.8 that
    is feasible) at strictness :data:`REFERENCE_EPS`: a value of the program, unique, used only to
    scale the coordinates of the next solves (a value: :meth:`_LamSearch.value`)."""
    trials = [lam] if lam is not None else sorted({float(v) for v in lam_grid}, key=lambda v: abs(v - 0.8))
    trials += [v for v in (0.05, 0.99) if v not in trials]
    eps, search.eps = search.eps, REFERENCE_EPS
    try:
        for trial in trials:
            gamma = search.value(trial)
            if math.isfinite(gamma):
                return gamma
    finally:
        search.eps = eps
    raise LmiInfeasibleError(_infeasible_message(problem, trials, search.statuses, solver_name))


def _infeasible_message(problem: _Problem, lams, statuses, solver_name: str) -> str:
    return (f"corrected DOB LMI (docs/theory.md §7) infeasible for every lam tried {sorted(round(v, 4) for v in lams)} "
            f"with tau_max = {problem.tau_max}, wbar = {describe(problem.wbar)}, dbar = {describe(problem.dbar)} "
            f"(solver {solver_name}: {', '.join(sorted(set(statuses)))}); reduce wbar/dbar or raise tau_max")


def _choose_lam(search: _LamSearch, lam, lam_grid, lam_tolerance: float) -> float | None:
    """The fixed ``lam``, or :func:`systems.lmi_program.refined_lam` on ``lam_grid`` (then on the grid
    with 0.05 and 0.99 added when no grid point is feasible)."""
    if lam is not None:
        return lam
    best = refined_lam(search.value, lam_grid, lam_tolerance)
    if best is None:
        best = refined_lam(search.value, sorted(set(lam_grid) | {0.05, 0.99}), lam_tolerance)
    return best


def _recover_design(problem: _Problem, sol: dict, lam: float, scale: np.ndarray, solver_name: str,
                    search: _LamSearch, n_solves: int, start: float) -> DobDesign:
    """Gains and Lyapunov data in original units from a scaled solution (linear solves, no explicit
    inverses of the solver's matrices), verified with numpy."""
    p = problem
    wbar, dbar, ws = p.wbar, p.dbar, p.w_scale
    S, S_inv = np.diag(scale), np.diag(1.0 / scale)
    Q1s, P2s = sol["Q1"], sol["P2"]
    K1 = np.linalg.solve(Q1s, sol["X1"].T).T @ S_inv if p.K1_fixed is None else p.K1_fixed
    V1 = np.linalg.solve(Q1s, sol["X2"].T).T @ S_inv
    K3 = ws * np.linalg.solve(P2s, sol["X3"]) @ S_inv if p.K3_fixed is None else p.K3_fixed
    Q1 = S @ Q1s @ S
    P1 = sym(np.linalg.inv(Q1))
    P2 = sym(P2s) / ws**2
    mu_w, mu_d = _multipliers(sol, wbar, dbar)
    mu_e = sol.get("mu_e", 0.0) / p.ebar**2 if p.ebar > 0 else 0.0
    mu_r = sol.get("mu_r", 0.0) / p.rbar**2 if p.rbar > 0 else 0.0
    bound = performance_bound(p.Cz, Q1)
    counts: dict[str, int] = {}
    for status in search.statuses:
        counts[status] = counts.get(status, 0) + 1
    design = DobDesign(
        K1=_frozen(K1), K2=_frozen(p.K2), K3=_frozen(K3), V1=_frozen(V1), V2=_frozen(p.V2),
        Wf=_frozen(p.Wf), Uf=_frozen(p.Uf), Phi=_frozen(p.Phi), Gamma=_frozen(p.Gamma),
        Q1=_frozen(sym(Q1)), P1=_frozen(P1), P2=_frozen(P2),
        lam=float(lam), mu_w=mu_w, mu_d=mu_d, wbar=_frozen_bound(wbar), dbar=_frozen_bound(dbar),
        tau_max=_frozen(p.tau_max), Cz=_frozen(p.Cz), bound=bound, solver=solver_name,
        solve_time_s=time.perf_counter() - start, n_solves=n_solves, k3_mode=p.k3_mode,
        state_scale=_frozen(scale), initial_errors=_frozen(p.initial), lam_history=tuple(search.history),
        ebar=p.ebar, mu_e=float(mu_e), rbar=p.rbar, mu_r=float(mu_r), solver_statuses=tuple(sorted(counts.items())),
    )
    certificate = design.verify()
    object.__setattr__(design, "certificate", certificate)
    object.__setattr__(design, "solve_time_s", time.perf_counter() - start)
    return design


def _multipliers(sol: dict, wbar, dbar) -> tuple:
    """mu_w, mu_d in original units from the scaled program's (w = diag(wbar) w_s, delta = diag(dbar)
    delta_s): numbers for scalar bounds, (r,) vectors (the diagonal) for per-joint bounds; mu_d = 0
    without a mismatch bound."""
    if np.ndim(wbar) == 0:
        mu_d = sol.get("mu_d", 0.0) / dbar**2 if dbar > 0 else 0.0
        return float(sol["mu_w"] / wbar**2), float(mu_d)
    mu_w = np.diag(sol["mu_w"]) / wbar**2
    mu_d = np.diag(sol["mu_d"]) / dbar**2 if "mu_d" in sol else np.zeros_like(wbar)
    return _frozen(mu_w), _frozen(mu_d)


def _frozen_bound(bound):
    return float(bound) if np.ndim(bound) == 0 else _frozen(bound)


@noting_solver("the vertex-form LMI design")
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
    K1=None,
    rbar: float = 0.0,
) -> DobDesign:
    """Design ``K1, V1`` (and ``K3`` if ``K3='joint'``) from the corrected LMI of docs/theory.md §7.

    Parameters: the nominal model ``Phi`` (N, N), ``Gamma`` (N, n); the disturbance model ``Wf`` (r, r),
    ``Uf`` (N, r) and the fixed feed-forward gains ``K2``, ``V2`` (n, N) (see
    :func:`default_disturbance_model`); ``tau_max`` (> 0, scalar or per joint, N m); ``wbar`` (> 0,
    bound on ``|w|``), ``dbar`` (>= 0, bound on the exosystem mismatch ``|delta|``; 0 drops that row):
    numbers bound the 2-norms (scalar form), (r,) vectors every component (per-joint form,
    ``|w_i| <= wbar_i``, ``|delta_i| <= dbar_i``, multipliers ``diag(mu_w)``, ``diag(mu_d)``:
    ``systems.lmi_bounds``); both in the same form;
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
    ``K1`` (n, N): given gains instead of designed ones (``X1 = K1 Q1``): the program then finds the
    certificate of that feedback (Lyapunov data, V1, multipliers) with the smallest bound. ``rbar``
    (>= 0, state units): bound on the 2-norm of ``r = (I - Gamma pinv(Gamma)) Lambda``, the part of
    the reference term outside range(Gamma), which the feed-forward ``-pinv(Gamma) Lambda`` cannot
    cancel: it enters ``xi(k+1) += r`` only (the observer predicts it); 0 drops it.

    Returns a verified :class:`DobDesign`. Raises ``ValueError`` naming a bad parameter,
    :class:`LmiInfeasibleError` when no ``lam`` gives a feasible LMI, :class:`CertificateError` when
    the solver's answer does not pass the numpy check.
    """
    start = time.perf_counter()
    problem = _with_options(_problem(Phi, Gamma, Wf, Uf, K2, V2, tau_max, wbar, dbar, Cz, K3, observer_pole,
                                     initial_errors, ebar), rbar, K1)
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
    sol, sol_scale = _selected(problem, search, scale, best_lam, gamma_best, polish_slack)
    # 4. gains in original units, verified with numpy
    return _recover_design(problem, sol, best_lam, sol_scale, solver_name, search, len(search.statuses), start)


def _selected(problem: _Problem, search: _LamSearch, scale: np.ndarray, lam: float, gamma_best: float,
              polish_slack: float) -> tuple[dict, np.ndarray]:
    """Step 3 of :func:`design_dob_gains`, the selection: gamma_z <= (1 + polish_slack) gamma*, min of the
    strictly convex weighted |x|^2, in coordinates scaled by sqrt(gamma*) (a value: unique, continuous
    in the data); the stage-1 point when it fails or for given gains (their certificate is the
    stage-1 optimum). Returns (solution, its coordinates)."""
    fallback = (search.cache[lam][1], search.scale)
    if problem.K1_fixed is not None:
        return fallback
    search.use(scale * math.sqrt(gamma_best), gamma_best)
    selected, _ = search.solve(lam, select_gamma=1.0 + polish_slack,
                               row_scales={"X1": problem.margins, "X2": problem.margins})
    return (selected, search.scale) if selected is not None else fallback


def _with_options(problem: _Problem, rbar, K1) -> _Problem:
    """``problem`` with the reference's unmatched input ``rbar`` and the given gains ``K1`` (validated by name)."""
    if rbar:
        problem = dataclasses.replace(problem, rbar=float(require_nonnegative("rbar", rbar)))
    if K1 is not None:
        fixed = np.asarray(K1, dtype=float)
        if fixed.shape != problem.Gamma.T.shape:
            raise ValueError(f"K1 must have shape {problem.Gamma.T.shape}, got {fixed.shape}")
        problem = dataclasses.replace(problem, K1_fixed=_frozen(fixed))
    return problem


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
