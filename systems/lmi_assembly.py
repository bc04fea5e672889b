"""The corrected LMI of docs/theory.md §7 as a Drake ``MathematicalProgram`` at a fixed decay rate
``lam``, in the scaled coordinates of ``systems.lmi_problem``: every vertex LMI (its shape
:func:`systems.lmi_certificate.vertex_lmi`, the one the numpy check uses), the linear region of the
saturation lemma, the performance bound, the initial errors, the budget and the cost of each stage
(min ``gamma_s``, then the selection). Each LMI is written once as a function of the named decision
matrices; its coefficient matrices come from one stacked evaluation (``systems.lmi_program``).
"""
from __future__ import annotations

import numpy as np

from systems.lmi_certificate import vertex_lmi
from systems.lmi_problem import _Scaled
from systems.lmi_program import Layout, block, lmi_program, selection_weights, transpose
from systems.lmi_solve import solve_accurately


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
    with_delta = bool(np.any(np.asarray(sc.ratio_d) > 0.0))
    with_e = sc.E is not None
    joint = sc.K3_obs is None
    p = sc.Cz.shape[0]
    layout = _program_layout(sc)
    I_n = np.eye(n)

    def assemble(v: dict) -> list[np.ndarray]:
        Q1, P2, X2 = v["Q1"], v["P2"], v["X2"]
        X1 = v["X1"] if sc.K1_s is None else sc.K1_s @ Q1      # given gains: X1 = K1 Q1, affine in Q1

        def shift(size: int) -> np.ndarray:
            return eps * np.eye(size)

        Aw = P2 @ sc.Wf + v["X3"] @ sc.Uf if joint else P2 @ sc.K3_obs
        mats = []
        # inputs: w, delta (w~_s(k+1) -= diag(dbar / ws) delta_s), e (xi_s += E e_s, w~_s -= K3_s E e_s);
        # scalar bounds: multipliers mu I; per-joint bounds: diag(mu) (systems.lmi_bounds)
        inputs = [(_multiplier(v, "mu_w", r, sc.per_joint), None, np.zeros((r, r)))]
        if with_delta:
            inputs.append((_multiplier(v, "mu_d", r, sc.per_joint), np.zeros((N, r)), -P2 * sc.ratio_d))
        if with_e:
            inputs.append((v["mu_e"] * np.eye(N), sc.E, -(v["X3"] if joint else P2 @ sc.K3_s) @ sc.E))
        if sc.R is not None:     # the reference's unmatched part: xi_s += R r_s only (the observer predicts it)
            inputs.append((v["mu_r"] * np.eye(sc.R.shape[1]), sc.R, np.zeros((r, sc.R.shape[1]))))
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


def _multiplier(v: dict, name: str, r: int, per_joint: bool) -> np.ndarray:
    """The weight of a bounded input in the LMI: ``mu I`` (a scalar variable) or ``diag(mu)`` (a
    diagonal variable, per-joint bounds)."""
    return v[name] if per_joint else v[name] * np.eye(r)


def _program_layout(sc: _Scaled) -> Layout:
    """The packed decision vector of the corrected LMI: Q1, P2, X1, X2 (X3 for a joint observer),
    the budget multipliers mu_w (mu_d with a mismatch bound, mu_e with the unmatched input), gamma."""
    N, n = sc.Gamma.shape
    r = sc.Uf.shape[1]
    layout = Layout()
    layout.add_sym("Q1", N)
    layout.add_sym("P2", r)
    if sc.K1_s is None:
        layout.add_full("X1", n, N)
    layout.add_full("X2", n, N)
    if sc.K3_obs is None:
        layout.add_full("X3", r, N)
    add = (lambda name: layout.add_diag(name, r)) if sc.per_joint else layout.add_scalar
    add("mu_w")
    if np.any(np.asarray(sc.ratio_d) > 0.0):
        add("mu_d")
    if sc.E is not None:
        layout.add_scalar("mu_e")
    if sc.R is not None:
        layout.add_scalar("mu_r")
    layout.add_scalar("gamma")
    return layout


def _add_budget_and_cost(prog, x, layout: Layout, lam: float, eps: float, select_gamma: float | None,
                         row_scales: dict | None) -> None:
    """The budget sum(mu) <= 1 - lam (strict by eps like every LMI: the solver meets a constraint
    to ~1e-8 only), and the cost of the stage: min gamma_s, or the selection at gamma_s <= select_gamma."""
    budget_vars = [x[i] for name in ("mu_w", "mu_d", "mu_e", "mu_r") if name in layout.entries
                   for i in range(layout.index(name), layout.index(name) + _entry_size(layout, name))]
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


def _entry_size(layout: Layout, name: str) -> int:
    """Number of decision variables of a scalar (1) or diagonal (n) entry."""
    entry = layout.entries[name]
    return entry[1] if entry[0] == "diag" else 1


def _solve_once(sc: _Scaled, lam: float, eps: float, p2_floor: float, solver, select_gamma: float | None = None,
                row_scales: dict | None = None, value_only: bool = False):
    """One solve of :func:`_build_program`; (unpacked solution or None, solver status). ``value_only``:
    see :func:`systems.lmi_solve.solve_accurately` (the caller keeps only the optimal value)."""
    prog, x, layout = _build_program(sc, lam, eps, p2_floor, select_gamma, row_scales)
    result = solve_accurately(solver, prog, value_only=value_only)
    status = result.get_solution_result()
    if not result.is_success():
        return None, status
    values = layout.unpack(np.asarray(result.GetSolution(x), dtype=float))
    if not np.all(np.isfinite(result.GetSolution(x))):
        return None, status
    return values, status
