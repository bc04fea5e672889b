"""The peak statement on a run (docs/certificate.md, "The peak statement"): its disturbance class
measured on the calibration episode, the statement of the design over it
(``systems.lmi_peak.peak_statement``) and its hypotheses checked on the certified run, as
(a)-(d) are for the ellipsoid (``diagrams.results.certificate``).

The class is measured on the last DOB calibration run (the one with the design that is kept) from its
entry sample into the design's ellipsoid on (:func:`class_measurement`) and multiplied by
``dob.margin``. The statement holds on a run when

(p1) the ellipsoid statement holds (the run is certified with (a)-(d)): the state is in E from the
     entry sample k0 on;
(p2) the loop is linear on E: every joint's feedback K1 xi + K2 F_hat stays below its torque limit on
     E and the design's bound on w (``systems.lmi_peak.linear_on_ellipsoid``, a property of the
     design); a design without it is claimed only when the run's own saturation flags are 0 from k0
     on (``linear_check`` says which);
(p3) the run's disturbance is in the class from k0 on: every joint's |w_j|, every window sum of
     delta_j (the windows that begin before k0 counted from k0), |e|_2 and the reference's |r|_2 within
     the class's bounds;
(p4) the run respects the statement: |(Cz xi(k0 + m))_i| <= min(b_i, p_i + b_i rho^m) at every
     sample after entry.

Bounds given in the configuration (no calibration run) measure no class: the statement is then not
claimed (``status``).
"""
from __future__ import annotations

import numpy as np

from diagrams.results.certificate import disturbance_change, lumped_disturbance, reference_mismatch, unmatched_part
from systems.lmi_peak import WINDOWS, DisturbanceClass, peak_statement, window_sums

__all__ = ["class_measurement", "disturbance_class", "check_peak", "peak_section"]


def _run_signals(log, reference, model, design, entry: int) -> tuple[np.ndarray, ...]:
    """w, delta = w(k+1) - Wf w(k), e and r of a loop from sample ``entry`` on (the transitions the
    certificate sees, ``diagrams.results.certificate.check_run``)."""
    F, w = lumped_disturbance(log, model)
    delta = disturbance_change(w, getattr(design, "Wf", None))
    r = reference_mismatch(reference, model, len(w))
    return w[entry:], delta[entry:], unmatched_part(F, model.Gamma)[entry:], r[entry:]


def _largest(rows: np.ndarray) -> float:
    return float(np.max(np.linalg.norm(rows, axis=1))) if len(rows) else 0.0


def class_measurement(log, reference, model, design, entry: int) -> dict:
    """The class measured on one run (its DOB loop ``log``, joint ``reference``) from sample ``entry``
    on, JSON-ready (no margin): per joint max |w_j| (``wbar``), the window sums of delta
    (``window_bounds``, one row per joint, one column per window of ``systems.lmi_peak.WINDOWS``),
    max |e|_2 (``ebar``) and max |r|_2 (``rbar``)."""
    w, delta, e, r = _run_signals(log, reference, model, design, entry)
    return {"windows": list(WINDOWS), "wbar": np.max(np.abs(w), axis=0).tolist(),
            "window_bounds": window_sums(delta, WINDOWS).tolist(), "ebar": _largest(e), "rbar": _largest(r)}


def disturbance_class(measurement: dict, margin: float) -> DisturbanceClass:
    """``margin`` x a :func:`class_measurement` (``dob.margin``)."""
    return DisturbanceClass(wbar=margin * np.asarray(measurement["wbar"]),
                            window_bounds=margin * np.asarray(measurement["window_bounds"]),
                            ebar=margin * float(measurement["ebar"]), windows=tuple(measurement["windows"]),
                            rbar=margin * float(measurement.get("rbar", 0.0)))


def _class_reason(run: dict, cls: DisturbanceClass) -> str | None:
    """(p3): the joints (and windows) whose measurement left the class; None when none did."""
    parts = [f"joint {j}: max |w_{j}| = {run['wbar'][j]:.4g} > {cls.wbar[j]:.4g}"
             for j in np.flatnonzero(np.asarray(run["wbar"]) > cls.wbar)]
    sums = np.asarray(run["window_bounds"])
    for j, column in zip(*np.nonzero(sums > cls.window_bounds)):
        L = cls.windows[column]
        what = "|delta_%d|" % j if L == 1 else f"the sum of delta_{j} over {L} samples"
        parts.append(f"joint {j}: {what} reached {sums[j, column]:.4g} > {cls.window_bounds[j, column]:.4g}")
    if run["ebar"] > cls.ebar:
        parts.append(f"max |e| = {run['ebar']:.3g} > {cls.ebar:.3g}")
    if run["rbar"] > cls.rbar:
        parts.append(f"the reference's max |r| = {run['rbar']:.3g} > {cls.rbar:.3g}")
    return ("(p3) after entry the run's disturbance left the class (N m): " + "; ".join(parts)) if parts else None


def check_peak(log, reference: np.ndarray, model, design, record: dict, statement, ellipsoid_reasons) -> dict:
    """The hypotheses (p1)-(p4) of the module docstring on the DOB loop ``log`` of a run whose
    ellipsoid check is ``record`` (``check_run``; ``ellipsoid_reasons`` its failed hypotheses) for
    the statement ``statement`` (``systems.lmi_peak.PeakStatement``); a JSON-ready record with
    ``reasons`` (empty: the statement holds on the run) and the run's own numbers."""
    exported = statement.to_json_dict()
    out = {key: exported[key] for key in ("peak_per_joint", "tight_per_joint", "ellipsoid_per_joint", "settle_samples")}
    out.update(reasons=[], statement=exported)
    entry = record.get("entry_sample")
    if ellipsoid_reasons or entry is None:
        out["reasons"].append("(p1) the ellipsoid statement does not hold on this run: "
                              + "; ".join(ellipsoid_reasons or ["no entry sample"]))
        return out
    F, w = lumped_disturbance(log, model)
    K = len(w)
    saturated = np.any(np.asarray(log.saturation)[entry:K] > 0.5)
    out["linear_check"] = ("design: the feedback stays below every limit on E" if statement.linear else
                           "the run: no joint saturated after entry" if not saturated else "failed")
    if out["linear_check"] == "failed":
        out["reasons"].append(f"(p2) the feedback can reach a torque limit on E (margins "
                              f"{np.round(statement.linear_margins, 4).tolist()} N m) and the run saturated after entry")
    run = class_measurement(log, reference, model, design, entry)
    out["run_class"] = run
    reason = _class_reason(run, statement.disturbance_class)
    if reason:
        out["reasons"].append(reason)
    xi = (np.hstack([log.q, log.v]) - reference)[entry:K]
    error = np.abs(xi @ np.asarray(design.Cz).T)
    allowed = statement.bound_at(np.arange(len(error)))
    settle = statement.settle_samples
    out["max_error_after_entry_per_joint"] = np.max(error, axis=0).tolist()
    out["max_error_after_settle_per_joint"] = np.max(error[settle:], axis=0).tolist() if len(error) > settle else None
    out["max_ratio_error_to_bound"] = float(np.max(error / allowed))
    if out["max_ratio_error_to_bound"] > 1.0:
        k, i = np.unravel_index(np.argmax(error / allowed), error.shape)
        out["reasons"].append(f"(p4) joint {i} at {k} samples after entry: |e| = {error[k, i]:.4g} > the statement's "
                              f"{allowed[k, i]:.4g} rad")
    return out


def peak_section(result, calibration: dict, config, ellipsoid_reasons: list) -> dict:
    """``metrics.json["joint"]["peak"]``: the statement over the class of the calibration's last DOB
    run (``dob.margin`` x its measurement), checked on the certified run's DOB loop; or why it is not
    claimed. ``certified`` true when (p1)-(p4) hold; ``statement`` is what ``dob_design.json`` exports
    as ``"peak"`` (the class and the statement's numbers, re-checkable with the design's matrices)."""
    runs = [step for step in calibration.get("iterations", []) if "peak_class_measured" in step]
    if not runs:
        return {"certified": False, "status": "not claimed: no calibration run measured the class "
                                              "(bounds given in the configuration)", "reasons": []}
    try:
        statement = peak_statement(result.design, disturbance_class(runs[-1]["peak_class_measured"],
                                                                    config.dob.margin))
    except ValueError as error:          # the loop does not contract in the design's norm: no statement
        return {"certified": False, "status": f"not claimed: {error}", "reasons": []}
    record = check_peak(result.loops["dob"], result.reference, result.model, result.design,
                        result.metrics["certificate"], statement, ellipsoid_reasons)
    record["class_source"] = f"{runs[-1]['run']} (calibration episode) x dob.margin {config.dob.margin:g}"
    record["certified"] = not record["reasons"]
    record["status"] = "certified" if record["certified"] else "not certified: " + "; ".join(record["reasons"])
    record["settle_s"] = statement.settle_samples * config.T
    return record
