"""The calibration loop of :func:`run_full`: bounds wbar, dbar of the lumped disturbance, the LMI
design from them, and the runs that check them (docs/theory.md §7).

Bounds must come from the scenario, not be chosen to fit: unless ``config.dob`` gives ``wbar`` and
``dbar``, a calibration run with the PD baseline measures w(k) = pinv(Gamma) F(k); the design uses
``margin`` x the measured max |w| and max |w(k+1) - w(k)| (with floors). After the run, w is
measured again on the DOB loop; if it exceeds the design's bounds, the design is redone with the
new measurement and the run repeated (at most ``max_redesigns`` times). Every step is recorded in
``result.calibration["iterations"]``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from diagrams.metrics import FullResult, disturbance_bounds, lumped_disturbance


def run_full_once(*args, **kwargs) -> FullResult:
    """:func:`diagrams.simulate.run_full_once` (imported at call time: ``diagrams.simulate``
    re-exports :func:`run_full` from this module)."""
    from diagrams.simulate import run_full_once as run_once

    return run_once(*args, **kwargs)


@dataclass
class _Bounds:
    """The bounds the next design uses and where they came from."""

    wbar: float
    dbar: float
    source: str                                   # "config" | "measured"
    iterations: list = field(default_factory=list)


def _initial_bounds(config, model, controllers_quiet: bool) -> _Bounds:
    """wbar, dbar from the configuration, or from a PD calibration run (``margin`` x measured, floors)."""
    dob = config.dob
    if dob.wbar is not None and dob.dbar is not None:
        return _Bounds(dob.wbar, dob.dbar, "config")
    duration = dob.calibration_duration or config.duration
    pd_run = run_full_once(config, None, model, ("pd",), include_lqr=False, quiet=controllers_quiet,
                           duration=duration, label="calibration (PD)")
    _, w = lumped_disturbance(pd_run.loops["pd"], model)
    measured = disturbance_bounds(w)
    wbar = dob.wbar if dob.wbar is not None else max(dob.margin * measured["wbar_measured"], dob.wbar_floor)
    dbar = dob.dbar if dob.dbar is not None else max(dob.margin * measured["dbar_measured"], dob.dbar_floor)
    record = {"run": "pd_calibration", "duration_s": duration, **measured, "wbar_design": wbar, "dbar_design": dbar}
    return _Bounds(wbar, dbar, "measured", [record])


def _candidate_bounds(bounds: _Bounds, previous: tuple[float, float] | None) -> list[tuple[float, float]]:
    """Bounds to try in order when the requested ones are infeasible.

    Bounds given in the config are not moved. On the first design: 1.0 .. 0.25 x the request (the
    margin, a floor or tau_max made it infeasible). On a redesign: geometrically towards the
    previous feasible bounds (the measurement was taken under the previous, too aggressive gains).
    """
    wbar, dbar = bounds.wbar, bounds.dbar
    if bounds.source == "config":
        return [(wbar, dbar)]
    if previous is None:
        return [(wbar * f, dbar * f) for f in (1.0, 0.9, 0.75, 0.5, 0.25)]
    return [(wbar, dbar)] + [(previous[0] ** (1 - t) * wbar ** t, previous[1] ** (1 - t) * dbar ** t)
                             for t in (0.5, 0.25)]


def _feasible_design(config, model, bounds: _Bounds, previous, attempt: int):
    """The first feasible design among :func:`_candidate_bounds` (bounds updated to it), or
    (None, the last LmiInfeasibleError)."""
    from diagrams.full import design_controller
    from systems.lmi import LmiInfeasibleError

    last_error = None
    for w_try, d_try in _candidate_bounds(bounds, previous):
        try:
            design = design_controller(config, model, w_try, d_try)
        except LmiInfeasibleError as error:
            last_error = error
            continue
        if (w_try, d_try) != (bounds.wbar, bounds.dbar):
            bounds.iterations.append({"run": f"backoff_{attempt}", "infeasible_wbar": bounds.wbar,
                                      "infeasible_dbar": bounds.dbar, "wbar_design": w_try, "dbar_design": d_try})
        bounds.wbar, bounds.dbar = w_try, d_try
        return design, None
    return None, last_error


def _run_label(attempt: int) -> str:
    return "full scenario" if attempt == 0 else f"full scenario (DOB redesign {attempt}: w exceeded the bounds)"


def _paper_preset_run(config, controllers, include_lqr: bool, quiet: bool) -> FullResult:
    """The paper's printed gains on the real arm: no calibration, no LMI, nothing certified."""
    from diagrams.full import paper_controller

    gains, model = paper_controller(config)
    result = run_full_once(config, gains, model, controllers, include_lqr, quiet, label="full scenario (paper preset)")
    result.calibration = {"source": "paper_preset", "iterations": [], **gains.summary()}
    result.metrics["certified"] = False
    return result


def run_full(config, controllers=None, include_lqr: bool = True, quiet: bool = True, max_redesigns: int = 2
             ) -> FullResult:
    """Design the DOB from the scenario's measured lumped disturbance, then run the full diagram
    (see the module docstring); ``result.calibration`` records every step."""
    from diagrams.full import nominal_model

    dob = config.dob
    if dob.preset == "paper":
        return _paper_preset_run(config, controllers, include_lqr, quiet)
    model = nominal_model(config)
    bounds = _initial_bounds(config, model, quiet)
    calibration: dict = {"iterations": bounds.iterations, "source": bounds.source}
    previous = None
    for attempt in range(max_redesigns + 1):
        design, error = _feasible_design(config, model, bounds, previous, attempt)
        if design is None:
            if previous is None:
                raise error
            # no feasible design for what the last run measured: keep that run (made with the last
            # feasible design); it is reported bounded or not, and uncertified
            bounds.iterations.append({"run": f"infeasible_{attempt}", "infeasible_wbar": bounds.wbar,
                                      "infeasible_dbar": bounds.dbar})
            calibration["uncertified_reason"] = (
                f"the LMI is infeasible for the measured bounds wbar = {bounds.wbar:.4g}, dbar = {bounds.dbar:.4g} "
                f"N m; the run kept the last feasible design (wbar = {previous[0]:.4g}, dbar = {previous[1]:.4g})")
            bounds.wbar, bounds.dbar = previous
            break
        previous = (bounds.wbar, bounds.dbar)
        result = run_full_once(config, design, model, controllers, include_lqr, quiet, label=_run_label(attempt))
        measured = result.metrics.get("lumped_disturbance", {})
        ok = (not measured or (measured["wbar_measured"] <= bounds.wbar and measured["dbar_measured"] <= bounds.dbar))
        bounds.iterations.append({"run": f"dob_{attempt}", **measured, "wbar_design": bounds.wbar,
                                  "dbar_design": bounds.dbar, "measured_within_design": ok})
        if ok or bounds.source == "config" or attempt == max_redesigns:
            break
        bounds.wbar = max(bounds.wbar, dob.margin * measured["wbar_measured"])
        bounds.dbar = max(bounds.dbar, dob.margin * measured["dbar_measured"])
    _conclude(result, calibration, bounds)
    return result


def _conclude(result: FullResult, calibration: dict, bounds: _Bounds) -> None:
    """Record the final bounds and whether the run is certified in ``result``."""
    calibration["wbar"], calibration["dbar"] = bounds.wbar, bounds.dbar
    within = [it["measured_within_design"] for it in bounds.iterations if "measured_within_design" in it]
    calibration["measured_within_design"] = bool(within[-1])
    calibration["certified"] = calibration["measured_within_design"]   # the run's own w inside the bounds used
    if not calibration["certified"]:
        # the design's ellipsoid assumed bounds the run exceeded: there is no certificate to be inside
        result.metrics["uncertified_design_bound"] = result.metrics.pop("certified_bound", None)
        result.metrics["certified_bound"] = None
        result.metrics["dob_inside_certified_bound_after_5s"] = False
    result.metrics["certified"] = calibration["certified"]
    result.calibration = calibration
