"""The DOB certificate on a run: its quantities and its four hypotheses (docs/certificate.md).

The one home of what the certificate measures on a run's logs, used by the calibration loop
(``diagrams.run.calibration``: bounds of another episode, the certified run's verdict) and by the
metrics (``diagrams.results.metrics``, ``diagrams.results.contact_metrics``): the lumped disturbance F(k)
and its matched part w(k) (:func:`lumped_disturbance`), the unmatched part e(k) (:func:`unmatched_part`),
the change delta(k) (:func:`disturbance_change`), their maxima (:func:`disturbance_bounds`,
:func:`measured_bounds`), the Lyapunov level V(k) (:func:`lyapunov_levels`) and the check
(:func:`check_run`).

The LMI design (``systems.lmi.design_dob_gains``) guarantees, for the model

    xi(k+1) = Phi xi + Gamma u - Gamma tau_e + F(k) + Lambda(k),   F(k) = Uf w(k),
    w(k+1) = Wf w(k) + delta(k),   |w| <= wbar,  |delta| <= dbar,

that the ellipsoid E = {V <= 1}, V = xi' P1 xi + w~' P2 w~ (w~ = w_hat - w), is invariant and
that |Cz xi| <= bound on E. On a run, F(k) is measured exactly (the residual of the nominal model,
:func:`lumped_disturbance`); its matched part is w = pinv(Gamma) F and the rest,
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

UNMATCHED_FRACTION = 0.5   # the unmatched part may use at most this fraction of the design's slack


def lumped_disturbance(log, model) -> tuple[np.ndarray, np.ndarray]:
    """F(k) of eq. (46)-(47) measured on a run's joint loop ``log`` (a ``diagrams.results.metrics.JointLog``),
    and its matched part w(k) = pinv(Gamma) F(k).

    ``q_bar(k+1) = Phi q_bar(k) + Gamma u(k) - Gamma tau_e(k) + F(k)`` with u = tau - G_hat(q) and
    the paper's tau_e = -interaction (docs/theory.md §6), so ``F = q_bar(k+1) - Phi q_bar - Gamma (u + interaction)``.
    The interaction torque of sample k is the one logged at kT (it varies slightly with q inside the
    period; that variation is part of F too).
    """
    q_bar = np.hstack([log.q, log.v])
    G_hat = np.array([model.gravity_torque(q) for q in log.q])
    u = log.torque - G_hat
    # the last row's torque is a repeat (see diagrams.run.simulate.held_rows), so the last transition is left out
    F = q_bar[1:-1] - q_bar[:-2] @ model.Phi.T - (u[:-2] + log.interaction[:-2]) @ model.Gamma.T
    w = F @ np.linalg.pinv(model.Gamma).T
    return F, w


def unmatched_part(F: np.ndarray, Gamma: np.ndarray) -> np.ndarray:
    """e(k) = F(k) - Gamma pinv(Gamma) F(k) (K, 2n): the part of the lumped disturbance outside
    range(Gamma), which the matched model F = Uf w (docs/certificate.md, hypothesis (b)) leaves out."""
    return F - F @ (Gamma @ np.linalg.pinv(Gamma)).T


def disturbance_change(w: np.ndarray, Wf: np.ndarray | None = None) -> np.ndarray:
    """delta(k) = w(k+1) - Wf w(k) (K-1, r) of the disturbance model w(k+1) = Wf w(k) + delta(k)
    (docs/certificate.md; ``Wf`` (r, r), None: the identity of ``default_disturbance_model``) [N m]."""
    if Wf is None:
        return w[1:] - w[:-1]
    return w[1:] - w[:-1] @ np.asarray(Wf, dtype=float).T


def disturbance_bounds(w: np.ndarray, Wf: np.ndarray | None = None) -> dict:
    """wbar = max |w(k)|, dbar = max |delta(k)| (2-norms, :func:`disturbance_change` with ``Wf``), measured."""
    steps = np.linalg.norm(disturbance_change(w, Wf), axis=1)
    return {"wbar_measured": float(np.max(np.linalg.norm(w, axis=1))),
            "dbar_measured": float(np.max(steps)) if len(steps) else 0.0,
            "dbar_measured_after_1s": float(np.max(steps[100:])) if len(steps) > 100 else None}


def measured_bounds(log, model, Wf: np.ndarray | None = None, start: int = 0) -> dict:
    """max |w|, max |delta| = max |w(k+1) - Wf w(k)| (N m; ``Wf`` None: the identity, the PD run's
    default disturbance model) and max |e| of the unmatched part (state units) of one loop, over the
    transitions from sample ``start`` on (``dob.certify_from_s`` / T): the calibration's measurement,
    with the same equations as :func:`check_run`."""
    F, w = lumped_disturbance(log, model)
    F, w = F[start:], w[start:]
    e = unmatched_part(F, model.Gamma)
    return {**disturbance_bounds(w, Wf), "ebar_measured": float(np.max(np.linalg.norm(e, axis=1)))}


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
