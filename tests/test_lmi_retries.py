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


def test_a_value_only_solve_keeps_its_first_success_or_reduced_accuracy_infeasibility():
    """``value_only`` (the decay-rate search's values): an ``AlmostSolved`` or ``AlmostPrimalInfeasible``
    try (the first or a retry) is final; ``NumericalError`` / ``InsufficientProgress`` tries are retried as before;
    without ``value_only`` the same scripts are retried (the first test)."""
    cases = [(("AlmostSolved", "Solved"), 1, "AlmostSolved"),
             (("AlmostPrimalInfeasible", "Solved"), 1, "AlmostPrimalInfeasible"),
             (("PrimalInfeasible",), 1, "PrimalInfeasible"),
             (("Solved",), 1, "Solved"),
             (("NumericalError", "AlmostSolved", "Solved"), 2, "AlmostSolved"),
             (("NumericalError", "AlmostPrimalInfeasible", "Solved"), 2, "AlmostPrimalInfeasible"),
             (("InsufficientProgress", "NumericalError", "NumericalError"), 3, "InsufficientProgress")]
    for script, calls, returned in cases:
        solver = ScriptedSolver(script)
        result = solve_accurately(solver, MathematicalProgram(), value_only=True)
        assert solver.fractions == list(STEP_FRACTIONS[:calls]), script
        assert result.status == returned, script
    solver = ScriptedSolver(("AlmostSolved", "Solved"))
    assert solve_accurately(solver, MathematicalProgram()).status == "Solved" and len(solver.fractions) == 2


def _counting_clarabel(monkeypatch):
    """Count the Clarabel solves of the vertex design (systems.lmi_assembly's solve_accurately)."""
    import systems.lmi_assembly as assembly

    calls = []
    original = assembly.solve_accurately

    def counted(solver, prog, extra=None, value_only=False):
        class Counting:
            def solver_id(self):
                return solver.solver_id()

            def Solve(self, *args):
                calls.append(value_only)
                return solver.Solve(*args)

        return original(Counting(), prog, extra, value_only)

    monkeypatch.setattr(assembly, "solve_accurately", counted)
    return calls


def test_the_value_only_search_gives_the_accurate_searchs_design_with_fewer_solves(monkeypatch):
    """The Monte-Carlo seed 0's first design (nominal arm, its calibrated wbar, dbar, ebar, rbar): the
    search with value-only solves against the same search with every value solved until ``Solved``
    (``_LamSearch.value`` = ``gamma``). Tolerances: tests/test_lmi_continuity.py's for a 1e-10 change of
    the data (gains 1e-3, bound 1e-6 relative: the solver's accuracy on the selected point); the
    decay rate within 1e-4 (the three tries' values agree to ~5e-7 relative; the parabolic rule's
    vertex moves by about that over its curvature: measured 1e-8). Both designs pass the test-side
    numpy re-check (tests/certificate_check.py); the value-only one takes fewer Clarabel solves, and
    every solve whose point becomes the design (the selected lam's stage 1, the selection) is an
    accurate one."""
    import systems.lmi as lmi
    from certificate_check import assert_certified
    from systems.arm import ArmParameters
    from systems.nominal_model import nominal_model_from_arm

    model = nominal_model_from_arm(ArmParameters(), 0.01)
    Wf, Uf, K2, V2, K3 = lmi.default_disturbance_model(model.Gamma, 0.5)
    inputs = dict(Phi=model.Phi, Gamma=model.Gamma, Wf=Wf, Uf=Uf, K2=K2, V2=V2, K3=K3, tau_max=5.0, wbar=0.3337,
                  dbar=0.1, ebar=4.07e-6, rbar=5.21e-4)
    calls = _counting_clarabel(monkeypatch)
    quick = lmi.design_dob_gains(**inputs)
    quick_calls = list(calls)
    calls.clear()
    monkeypatch.setattr(lmi._LamSearch, "value", lambda self, lam: self.gamma(lam))
    accurate = lmi.design_dob_gains(**inputs)
    for name in ("K1", "V1", "P1", "P2"):
        a, b = getattr(quick, name), getattr(accurate, name)
        assert np.linalg.norm(a - b) <= 1e-3 * np.linalg.norm(b), name
    assert abs(quick.bound - accurate.bound) <= 1e-6 * accurate.bound
    assert abs(quick.lam - accurate.lam) <= 1e-4
    assert_certified(quick)
    assert_certified(accurate)
    assert not any(calls)                       # the accurate search asked for no value-only solve
    assert len(quick_calls) < len(calls), (len(quick_calls), len(calls))
    assert quick_calls[-1] is False and quick_calls[-2] is False   # the selected lam's stage 1, the selection


def test_a_value_cached_lam_is_solved_again_accurately_when_its_point_is_wanted(monkeypatch):
    """``_LamSearch.gamma(lam)`` after ``value(lam)``: one more solve, accurate (its point may become
    the design); ``value`` after ``gamma`` reuses the accurate entry; the history lists lam once."""
    import systems.lmi as lmi
    from systems.arm import ArmParameters
    from systems.nominal_model import nominal_model_from_arm

    model = nominal_model_from_arm(ArmParameters(), 0.01)
    Wf, Uf, K2, V2, K3 = lmi.default_disturbance_model(model.Gamma, 0.5)
    problem = lmi._problem(model.Phi, model.Gamma, Wf, Uf, K2, V2, 5.0, 0.385, 0.125, None, K3, 0.5, None, 0.0)
    from systems.lmi_solve import _make_solver

    calls = _counting_clarabel(monkeypatch)
    search = lmi._LamSearch(problem, lmi._state_scale(model.Gamma, "auto"), 1e-6, 1e-6, _make_solver("clarabel"))
    value = search.value(0.8)
    assert calls == [True] * len(calls) and len(calls) >= 1
    calls.clear()
    gamma = search.gamma(0.8)
    assert calls and not any(calls)
    assert math.isfinite(value) and abs(value - gamma) <= 1e-4 * gamma
    calls.clear()
    assert search.value(0.8) == gamma and search.gamma(0.8) == gamma and calls == []
    assert [lam for lam, _ in search.history] == [0.8]
