"""systems.lmi.solve_accurately: Clarabel's step fractions 0.95, 0.9, 0.8 until ``Solved``, except after
a first try that certifies infeasibility (``PrimalInfeasible``), which is final."""
from types import SimpleNamespace

from pydrake.solvers import ClarabelSolver, MathematicalProgram

from systems.lmi import STEP_FRACTIONS, solve_accurately


class ScriptedSolver:
    """A solver that answers the statuses of ``script`` in turn (Clarabel's id, so options are Clarabel's)."""

    def __init__(self, script):
        self.script, self.fractions = list(script), []

    def solver_id(self):
        return ClarabelSolver.id()

    def Solve(self, prog, x0, options):
        self.fractions.append(options.options["Clarabel"]["max_step_fraction"])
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
