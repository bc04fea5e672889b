"""The hypotheses of the DOB certificate, checked on a run (docs/certificate.md).

The LMI design (``systems.lmi.design_dob_gains``) guarantees, for the model

    xi(k+1) = Phi xi + Gamma u - Gamma tau_e + F(k) + Lambda(k),   F(k) = Uf w(k),
    w(k+1) = Wf w(k) + delta(k),   |w| <= wbar,  |delta| <= dbar,

that the ellipsoid E = {V <= 1}, V = xi' P1 xi + w~' P2 w~ (w~ = w_hat - w), is invariant and
that |Cz xi| <= bound on E. On a run, F(k) is measured exactly (the residual of the nominal model,
``diagrams.results.metrics.lumped_disturbance``); its matched part is w = pinv(Gamma) F and the rest,
e = F - Gamma pinv(Gamma) F, is not in the model. :func:`check_run` records

(a) V(k) along the run and the first sample ``entry`` with V <= 1 at or after ``start_time`` (the
    bound is claimed from there; ``start_time`` is ``dob.certify_from_s``, fixed before the run);
(b) the unmatched part, max_k |e(k)| over the whole run. It holds when one of these holds:
    - the design includes e as its own bounded input (``design.ebar`` > 0) and max |e| <= ebar;
    - else, with e, the state after one step moves by (e, -K3 e) (the observer sees e through xi),
      so V(k+1)^1/2 <= (lam V(k) + mu_w |w(k)|^2 + mu_d |delta(k)|^2)^1/2 + |(e, -K3 e)|_Pbar:
      either ``max_k |(e(k), -K3 e(k))|_Pbar`` is below ``UNMATCHED_FRACTION`` of the slack the
      design leaves at its bounds, ``1 - (1 - budget_margin)^1/2``, or the right-hand side with
      the run's own |w(k)|, |delta(k)| (inside the bounds by (c)) is <= 1 at every sample after entry;
(c) max |w(k)| <= wbar and max |delta(k)| <= dbar from the entry sample on (whole-run maxima reported),
    for bounds fixed before the run;
(d) V(k) <= 1 and |Cz xi(k)| <= bound at every sample from ``entry`` on.
"""
from __future__ import annotations

import numpy as np
from diagrams.results.metrics import disturbance_change, lumped_disturbance, unmatched_part

UNMATCHED_FRACTION = 0.5   # the unmatched part may use at most this fraction of the design's slack


def _quadratic(X: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Row-wise x' P x of the rows of X."""
    return np.einsum("ki,ij,kj->k", X, P, X)


def lyapunov_levels(xi: np.ndarray, w_tilde: np.ndarray, design) -> np.ndarray:
    """V(k) = xi' P1 xi + w~' P2 w~ per row."""
    return _quadratic(xi, design.P1) + _quadratic(w_tilde, design.P2)


def check_run(log, reference: np.ndarray, t: np.ndarray, model, design, start_time: float = 0.0) -> dict:
    """The four hypotheses on the DOB loop ``log`` (``diagrams.results.metrics.JointLog``) of a run with
    joint reference ``reference`` (N, 2n) at times ``t`` [s], claimed from the first entry at or after
    ``start_time`` [s]; returns the JSON-ready record with ``reasons`` (empty when every hypothesis
    holds)."""
    F, w = lumped_disturbance(log, model)                 # transitions k -> k+1, k = 0..K-1
    K = len(w)
    xi = (np.hstack([log.q, log.v]) - reference)[:K]       # xi_e(k)
    w_hat = log.disturbance_estimate[:K] @ np.linalg.pinv(design.Uf).T   # F_hat = Uf w_hat
    w_tilde = w_hat - w
    V = lyapunov_levels(xi, w_tilde, design)
    delta = disturbance_change(w, design.Wf)
    # (b) the unmatched part and its effect on the Lyapunov level
    e = unmatched_part(F, design.Gamma)
    e_level = np.sqrt(_quadratic(e, design.P1) + _quadratic(e @ design.K3.T, design.P2))
    budget_margin = 1.0 - design.lam - design.mu_w * design.wbar ** 2 - design.mu_d * design.dbar ** 2
    tolerance = 1.0 - np.sqrt(max(0.0, 1.0 - budget_margin))
    # per step, with the run's own |w(k)|, |delta(k)| (valid when (c) holds)
    w_norm = np.linalg.norm(w, axis=1)
    d_norm = np.concatenate([np.linalg.norm(delta, axis=1), [0.0]])
    step_slack = 1.0 - np.sqrt(design.lam + design.mu_w * w_norm ** 2 + design.mu_d * d_norm ** 2) - e_level
    claimable = np.asarray(t)[:K] >= start_time - 1e-9      # samples at or after the declared claim start
    inside = np.flatnonzero((V <= 1.0) & claimable)
    entry = int(inside[0]) if len(inside) else None
    reasons: list[str] = []
    record = {"initial_level": float(V[0]), "initial_state_in_ellipsoid": bool(V[0] <= 1.0),
              "claim_start_s": float(start_time),
              "entry_sample": entry, "entry_time_s": None if entry is None else float(t[entry]),
              "unmatched_F_max": float(np.max(np.linalg.norm(e, axis=1))),
              "unmatched_level_max": float(np.max(e_level)), "unmatched_tolerance": float(tolerance),
              "unmatched_fraction_allowed": UNMATCHED_FRACTION,
              "wbar_run": float(np.max(w_norm)), "dbar_run": float(np.max(d_norm)),
              "wbar_design": float(design.wbar), "dbar_design": float(design.dbar)}
    after = slice(entry if entry is not None else K, K)
    if entry is None:
        low = float(np.min(V[claimable])) if np.any(claimable) else float("nan")
        reasons.append(f"(a) the state never enters the ellipsoid at or after {start_time:g} s (min V = {low:.4g} > 1)")
    else:
        # the statement needs the bounds from the entry sample on (the whole-run maxima are reported too)
        record["wbar_after_entry"] = float(np.max(w_norm[after])) if entry < K else 0.0
        record["dbar_after_entry"] = float(np.max(d_norm[after])) if entry < K else 0.0
        if record["wbar_after_entry"] > design.wbar or record["dbar_after_entry"] > design.dbar:
            reasons.append(f"(c) after entry the run's lumped disturbance left the design bounds: max |w| = "
                           f"{record['wbar_after_entry']:.4g} (wbar {design.wbar:.4g}), max |delta| = "
                           f"{record['dbar_after_entry']:.4g} (dbar {design.dbar:.4g}) N m")
    ebar = float(getattr(design, "ebar", 0.0))
    by_input = ebar > 0.0 and record["unmatched_F_max"] <= ebar
    by_fraction = record["unmatched_level_max"] <= UNMATCHED_FRACTION * tolerance
    by_step = bool(np.all(step_slack[after] >= 0.0)) if entry is not None else False
    record["ebar_design"] = ebar
    record["unmatched_check"] = ("design input: max |e| <= ebar" if by_input else
                                 "below the stated fraction of the design's tolerance" if by_fraction else
                                 "per-step condition with the run's own |w|, |delta|" if by_step else "failed")
    record["min_step_slack"] = float(np.min(step_slack[after])) if entry is not None and entry < K else None
    if not (by_input or by_fraction or by_step):
        reasons.append(f"(b) the unmatched part of F (max |e| = {record['unmatched_F_max']:.3g}, design ebar "
                       f"{ebar:.3g}; Pbar-level {record['unmatched_level_max']:.3g} vs {UNMATCHED_FRACTION:g} x "
                       f"tolerance {tolerance:.3g}) is not covered and the per-step condition fails")
    error = np.linalg.norm(xi @ design.Cz.T, axis=1)
    if entry is not None:
        record["max_level_after_entry"] = float(np.max(V[after]))
        record["max_error_after_entry"] = float(np.max(error[after]))
        if record["max_level_after_entry"] > 1.0 or record["max_error_after_entry"] > design.bound:
            reasons.append(f"(d) after entry the run leaves the ellipsoid (max V = {record['max_level_after_entry']:.4g}) "
                           f"or the bound (max |Cz xi| = {record['max_error_after_entry']:.4g} > {design.bound:.4g})")
    record["reasons"] = reasons
    return record
