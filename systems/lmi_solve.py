"""Solving the LMI programs (both certificate forms): the solvers by name, Clarabel's options and
:func:`solve_accurately` (Clarabel's step fractions :data:`STEP_FRACTIONS` until it reports
``Solved``; a certified infeasibility is final) at the stated tolerance :data:`CLARABEL_TOL`.

A solver's status only steers a design (which solves count); the certificate is the numpy check
(``systems.lmi_certificate``, ``systems.lmi_sector``).
"""
from __future__ import annotations

import contextlib
import functools

from systems.notes import collected_drake_log, note_once

__all__ = ["SOLVERS", "STEP_FRACTIONS", "CLARABEL_TOL", "clarabel_options", "solve_accurately", "solver_notes",
           "noting_solver"]


SOLVERS = ("clarabel", "csdp", "scs")


def _make_solver(name: str):
    from pydrake.solvers import ClarabelSolver, CsdpSolver, ScsSolver

    solver = {"clarabel": ClarabelSolver, "csdp": CsdpSolver, "scs": ScsSolver}[name]()
    if not (solver.available() and solver.enabled()):
        raise ValueError(f"solver {name!r} is not available/enabled in this Drake build")
    return solver


STEP_FRACTIONS = (0.95, 0.9, 0.8)   # Clarabel's max_step_fraction (default 0.99), tried in turn

#: Clarabel's full-accuracy tolerances (``tol_gap_abs``, ``tol_gap_rel``, ``tol_feas``,
#: ``tol_infeas_abs``, ``tol_infeas_rel``) in every solve of both designs. It is Clarabel's own default
#: (Clarabel's settings documentation), passed explicitly so that the value the tests and docs quote
#: is the one the solver gets. The programs are in scaled coordinates (decision variables O(1)), so
#: it is also the accuracy of the selected point before the recovery to original units; what that
#: means for the gains and the bound is measured in tests/test_lmi_continuity.py. ``Solved`` means
#: met to it; ``AlmostSolved`` only to Clarabel's reduced tolerances (5e-5, 1e-4 on feasibility).
CLARABEL_TOL = 1e-8
CLARABEL_TOLERANCE_OPTIONS = ("tol_gap_abs", "tol_gap_rel", "tol_feas", "tol_infeas_abs", "tol_infeas_rel")


def clarabel_options(solver, step_fraction: float, extra: dict | None = None):
    """Drake ``SolverOptions``: for Clarabel, its interior-point step limited to ``step_fraction`` of
    the distance to the boundary and its full-accuracy tolerances at :data:`CLARABEL_TOL`; then the
    ``extra`` options (other solvers get only these)."""
    from pydrake.solvers import ClarabelSolver, SolverOptions

    options = SolverOptions()
    if solver.solver_id() == ClarabelSolver.id():
        options.SetOption(solver.solver_id(), "max_step_fraction", float(step_fraction))
        for name in CLARABEL_TOLERANCE_OPTIONS:
            options.SetOption(solver.solver_id(), name, CLARABEL_TOL)
    for name, value in (extra or {}).items():
        options.SetOption(solver.solver_id(), name, value)
    return options


def _fully_solved(result) -> bool:
    """Success, and for Clarabel its own status ``Solved`` (met to :data:`CLARABEL_TOL`; Drake also
    reports its ``AlmostSolved``, met only to the reduced tolerances ~5e-5, as success)."""
    if not result.is_success():
        return False
    status = getattr(result.get_solver_details(), "status", "Solved")
    return not isinstance(status, str) or status == "Solved"


def solve_accurately(solver, prog, extra: dict | None = None, value_only: bool = False):
    """Solve ``prog`` with Clarabel's step fraction 0.95, else 0.9, else 0.8 (:data:`STEP_FRACTIONS`)
    until Clarabel reports ``Solved``: at its default 0.99 the selection program of docs/theory.md §7
    ends ``AlmostSolved`` for some data, and its point then reproduces only to ~1e-3. Returns the
    first fully solved result, else the last successful one, else the last result.

    A first try that ends with Clarabel's ``PrimalInfeasible`` (a certificate of infeasibility met to
    its full tolerances, not ``AlmostPrimalInfeasible``) is returned at once: a shorter step does not
    make the program feasible (Monte-Carlo seeds 0-2: 21 such first tries, none of whose retries at
    0.9 and 0.8 succeeded; the retries were ~5 % of a row's CPU).

    ``value_only``: the caller reads only the optimal value (the decay-rate search's values, which
    only steer the choice of ``lam``; no point of such a solve becomes a design): the first try that
    is a success (``Solved`` or ``AlmostSolved``, whose objective is met to Clarabel's
    reduced gap tolerance 5e-5 relative; measured: the three tries' values agree to 5e-7) or an
    infeasibility certificate (``PrimalInfeasible``, or ``AlmostPrimalInfeasible`` at reduced accuracy;
    Monte-Carlo seeds 0, 2, 3: none of the latter's retries succeeded) is final; a ``NumericalError`` /
    ``InsufficientProgress`` try is retried as above."""
    best = None
    for fraction in STEP_FRACTIONS:
        result = solver.Solve(prog, None, clarabel_options(solver, fraction, extra))
        if _fully_solved(result) or value_only and _value_final(result):
            return result
        if result.is_success() or best is None:
            best = result
        if fraction == STEP_FRACTIONS[0] and _certified_infeasible(result):
            return result
    return best


def _value_final(result) -> bool:
    """A try whose value a search may keep (``value_only``): a success, or Clarabel's ``PrimalInfeasible``
    / ``AlmostPrimalInfeasible`` (an infeasibility certificate at full or reduced accuracy)."""
    status = getattr(result.get_solver_details(), "status", None)
    return result.is_success() or status in ("PrimalInfeasible", "AlmostPrimalInfeasible")


def _certified_infeasible(result) -> bool:
    """Clarabel's own status ``PrimalInfeasible`` (its infeasibility certificate at full accuracy)."""
    return not result.is_success() and getattr(result.get_solver_details(), "status", None) == "PrimalInfeasible"


@contextlib.contextmanager
def solver_notes(what: str):
    """Collect drake's log messages during the solves of one design and print each distinct one once
    per process as a ``note:`` line on stderr, with how often it came; none reaches the output raw
    (``systems.notes``: the one home of the project's notes).

    Clarabel reports ``NumericalError`` / ``InsufficientProgress`` (at INFO, through drake's Python
    logger) on some solves of a search -- typically a decay rate ``lam`` where the LMI is (nearly)
    infeasible; those solves only steer the search and are counted in the design's
    ``solver_statuses``; the certificate is the numpy check. ``what``: the design, for the note."""
    with collected_drake_log() as collector:
        yield
    for message, count in collector.found.items():
        note_once(f"solver: {message}", f"{what}: the LMI solver reported \"{message}\" ({count} time"
                  f"{'s' if count > 1 else ''}; such solves only steer the search, the certificate is the numpy check)")


def noting_solver(what: str):
    """Decorator: every call of the design function runs inside :func:`solver_notes` (``what``)."""
    def wrap(function):
        @functools.wraps(function)
        def noted(*args, **kwargs):
            with solver_notes(what):
                return function(*args, **kwargs)
        return noted
    return wrap
