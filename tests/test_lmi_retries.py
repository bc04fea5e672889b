"""systems.lmi.solve_accurately: Clarabel's step fractions 0.95, 0.9, 0.8 until ``Solved``, except after
a first try that certifies infeasibility (``PrimalInfeasible``), which is final; every try at the
stated tolerance ``CLARABEL_TOL``."""
import math
from types import SimpleNamespace

import numpy as np

from pydrake.solvers import ClarabelSolver, MathematicalProgram

from systems.lmi import CLARABEL_TOL, STEP_FRACTIONS, solve_accurately
from systems.lmi_solve import CLARABEL_TOLERANCE_OPTIONS


class ScriptedSolver:
    """A solver that answers the statuses of ``script`` in turn (Clarabel's id, so options are Clarabel's)."""

    def __init__(self, script):
        self.script, self.fractions, self.options = list(script), [], []

    def solver_id(self):
        return ClarabelSolver.id()

    def Solve(self, prog, x0, options):
        self.fractions.append(options.options["Clarabel"]["max_step_fraction"])
        self.options.append(dict(options.options["Clarabel"]))
        status = self.script[len(self.fractions) - 1]
        success = status in ("Solved", "AlmostSolved")
        return SimpleNamespace(is_success=lambda: success, get_solver_details=lambda: SimpleNamespace(status=status),
                               status=status)


def test_a_certified_infeasible_first_try_is_final_and_everything_else_is_retried():
    cases = [(("PrimalInfeasible",), 1, "PrimalInfeasible"),
             (("AlmostPrimalInfeasible", "PrimalInfeasible", "PrimalInfeasible"), 3, "AlmostPrimalInfeasible"),
             (("NumericalError", "Solved"), 2, "Solved"),
             (("AlmostSolved", "AlmostSolved", "AlmostSolved"), 3, "AlmostSolved"),
             (("AlmostSolved", "PrimalInfeasible", "NumericalError"), 3, "AlmostSolved")]
    for script, calls, returned in cases:
        solver = ScriptedSolver(script)
        result = solve_accurately(solver, MathematicalProgram())
        assert solver.fractions == list(STEP_FRACTIONS[:calls]), script
        assert result.status == returned, script


def test_every_try_runs_at_the_stated_tolerance():
    """Clarabel's five full-accuracy tolerances are CLARABEL_TOL (1e-8, the value tests and docs quote)
    in every try, next to the step fraction and the caller's extra options."""
    solver = ScriptedSolver(("NumericalError", "AlmostSolved", "AlmostSolved"))
    solve_accurately(solver, MathematicalProgram(), {"chordal_decomposition_compact": False})
    assert len(solver.options) == len(STEP_FRACTIONS)
    assert set(CLARABEL_TOLERANCE_OPTIONS) == {"tol_gap_abs", "tol_gap_rel", "tol_feas", "tol_infeas_abs",
                                               "tol_infeas_rel"}
    for options, fraction in zip(solver.options, STEP_FRACTIONS):
        assert options == {"max_step_fraction": fraction, "chordal_decomposition_compact": False,
                           **{name: CLARABEL_TOL for name in CLARABEL_TOLERANCE_OPTIONS}}


def test_the_stated_tolerance_reaches_clarabel():
    """Real Clarabel: min <C, X> s.t. tr X = 1, X >= 0 has the optimum lambda_min(C) = 2 - sqrt(2)
    (C tridiagonal 2, 1). At CLARABEL_TOL the optimum is met to ~CLARABEL_TOL; a looser tolerance passed
    the same way (as an extra option, which overrides it) gives a visibly worse point: the option
    names are Clarabel's and are applied."""
    C = np.array([[2.0, 1.0, 0.0], [1.0, 2.0, 1.0], [0.0, 1.0, 2.0]])
    prog = MathematicalProgram()
    X = prog.NewSymmetricContinuousVariables(3, "X")
    prog.AddPositiveSemidefiniteConstraint(X)
    prog.AddLinearCost(sum(C[i, j] * X[i, j] for i in range(3) for j in range(3)))
    prog.AddLinearConstraint(X[0, 0] + X[1, 1] + X[2, 2] == 1.0)
    optimum = 2.0 - math.sqrt(2.0)
    accurate = solve_accurately(ClarabelSolver(), prog)
    assert accurate.get_solver_details().status == "Solved"
    assert abs(accurate.get_optimal_cost() - optimum) <= 10 * CLARABEL_TOL
    loose = solve_accurately(ClarabelSolver(), prog, {name: 1e-3 for name in CLARABEL_TOLERANCE_OPTIONS})
    assert abs(loose.get_optimal_cost() - optimum) > 100 * CLARABEL_TOL


def test_clarabel_certifies_a_plainly_infeasible_lmi_at_the_first_try():
    """Real Clarabel on X >= 0 (2x2 PSD), X_00 <= -1: one solve, not a success."""
    prog = MathematicalProgram()
    X = prog.NewSymmetricContinuousVariables(2, "X")
    prog.AddPositiveSemidefiniteConstraint(X)
    prog.AddLinearConstraint(X[0, 0] <= -1.0)
    solver, calls = ClarabelSolver(), []

    class Counting:
        def solver_id(self):
            return solver.solver_id()

        def Solve(self, *args):
            calls.append(1)
            return solver.Solve(*args)

    result = solve_accurately(Counting(), prog)
    assert not result.is_success() and result.get_solver_details().status == "PrimalInfeasible"
    assert len(calls) == 1


def test_the_solvers_log_lines_become_notes_once_each_and_never_raw(capfd):
    """drake's log lines during a design (Clarabel's INFO "NumericalError" reaches Python through the
    "drake" logger, whose C++ sink also calls logging.basicConfig() on a root logger without handlers)
    come out as one ``note:`` line per distinct message, with its count, and the same message again
    (another design of the same process) is not repeated; the root logger keeps no handler."""
    import logging
    import uuid

    from systems.lmi_solve import solver_notes

    message = f"Clarabel returns NumericalError (test {uuid.uuid4().hex[:8]})"
    root_handlers = list(logging.getLogger().handlers)
    with solver_notes("the test design"):
        for _ in range(3):
            logging.getLogger("drake").info(message)
        logging.basicConfig()                    # what the sink does: no effect with the placeholder in place
    with solver_notes("the test design"):
        logging.getLogger("drake").info(message)
    err = capfd.readouterr().err
    assert err.splitlines() == [f'note: the test design: the LMI solver reported "{message}" (3 times; such solves '
                                "only steer the search, the certificate is the numpy check)"]
    assert logging.getLogger().handlers == root_handlers
