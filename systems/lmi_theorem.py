"""Theorem 5.1 of the paper as printed: the condition ``S4 < 0`` (eq. 68) over all ``2^n``
saturation vertices, in a Drake ``MathematicalProgram``. Its (3, 3) block is the zero matrix, so it
is infeasible for any data (erratum E7); :func:`theorem_5_1` returns the solver's verdict, checked
with numpy at any point the solver calls feasible, and never raises on infeasibility. The corrected
design is ``systems.lmi.design_dob_gains``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from systems.lmi_certificate import saturation_vertices
from systems.lmi_problem import _model_matrices
from systems.lmi_program import Layout, block, lmi_program, sym, transpose
from systems.lmi_solve import SOLVERS, _make_solver
from systems.validation import require_choice, require_positive

__all__ = ["Theorem51Result", "theorem_5_1"]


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
