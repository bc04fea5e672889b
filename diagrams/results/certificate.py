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
(b) the unmatched parts, the plant's e and the reference's r, from the entry sample on (the samples
    the statement needs; whole-run maxima reported). It holds when one of these holds:
    - the design includes each as its own bounded input (``design.ebar``, ``design.rbar`` > 0) and
      max |e| <= ebar, max |r| <= rbar after entry;
    - else, with e, the state after one step moves by (e, -K3 e) (the observer sees e through xi),
      so V(k+1)^1/2 <= (lam V(k) + mu_w |w(k)|^2 + mu_d |delta(k)|^2)^1/2 + |(e, -K3 e)|_Pbar:
      either ``max_k |(e(k), -K3 e(k))|_Pbar`` is below ``UNMATCHED_FRACTION`` of the slack the
      design leaves at its bounds, ``1 - (1 - budget_margin)^1/2``, or the right-hand side with
      the run's own |w(k)|, |delta(k)| (inside the bounds by (c)) is <= 1 at every sample after entry;
(c) max |w(k)| <= wbar and max |delta(k)| <= dbar from the entry sample on (whole-run maxima reported),
    for bounds fixed before the run: 2-norms for a design with scalar bounds, every joint's
    |w_i| <= wbar_i, |delta_i| <= dbar_i for per-joint bounds (``systems.lmi_bounds``; the reason
    names the joints that left their bounds);
(d) V(k) <= 1, |Cz xi(k)| <= bound and every joint's |(Cz xi(k))_i| <= b_i = sqrt(Cz_i Q1 Cz_i') at
    every sample from ``entry`` on.
"""
from __future__ import annotations

import functools

import numpy as np

from systems.lmi_bounds import budget_use, describe, exceeded, form_of, measured_max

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
    u = log.torque - nominal_gravity(model, log.q)
    # the last row's torque is a repeat (see diagrams.run.simulate.held_rows), so the last transition is left out
    F = q_bar[1:-1] - q_bar[:-2] @ model.Phi.T - (u[:-2] + log.interaction[:-2]) @ model.Gamma.T
    w = F @ np.linalg.pinv(model.Gamma).T
    return F, w


def nominal_gravity(model, q: np.ndarray) -> np.ndarray:
    """G_hat(q(k)) (K, n) [N m] of ``model`` for the rows of ``q`` (K, n). A run's log is measured
    several times (the calibration's bounds, the hypotheses, the peak statement): the rows are
    computed once per (model, q) and reused (:func:`_gravity_rows`: the same bits)."""
    q = np.ascontiguousarray(q, dtype=float)
    try:
        hash(model)
    except TypeError:                         # a model object that cannot be a key: computed each time
        return _gravity_rows.__wrapped__(model, q.tobytes(), q.shape).copy()
    return _gravity_rows(model, q.tobytes(), q.shape).copy()


@functools.lru_cache(maxsize=8)
def _gravity_rows(model, q_bytes: bytes, shape: tuple) -> np.ndarray:
    """G_hat of each row of the (K, n) array in ``q_bytes``; keyed by the model object itself (kept
    alive by the cache, so its identity cannot be reused) and the exact bytes of q. Thread-safe."""
    q = np.frombuffer(q_bytes, dtype=float).reshape(shape)
    rows = np.array([model.gravity_torque(row) for row in q]).reshape(shape[0], -1)
    rows.flags.writeable = False
    return rows


def unmatched_part(F: np.ndarray, Gamma: np.ndarray) -> np.ndarray:
    """e(k) = F(k) - Gamma pinv(Gamma) F(k) (K, 2n): the part of the lumped disturbance outside
    range(Gamma), which the matched model F = Uf w (docs/certificate.md, hypothesis (b)) leaves out."""
    return F - F @ (Gamma @ np.linalg.pinv(Gamma)).T


def reference_mismatch(reference: np.ndarray, model, count: int) -> np.ndarray:
    """r(k) = (I - Gamma pinv(Gamma)) Lambda(k), Lambda(k) = Phi q_bar_r(k) - q_bar_r(k+1), k < ``count``
    ((count, 2n), state units): the part of the reference term of eq. (48) outside range(Gamma). The
    feed-forward ``-pinv(Gamma) Lambda`` of eq. (53) cancels the rest; r enters xi(k+1) directly
    (xi(k+1) = Phi xi + Gamma sat(v) + F + r) and not the observer error (eq. 56 predicts it). It is
    zero only for a reference that is a trajectory of the nominal ZOH model; a reference whose
    position is the integral of its velocity leaves about T^2/2 times its acceleration."""
    reference = np.asarray(reference, dtype=float)
    Lam = reference[:count] @ model.Phi.T - reference[1:count + 1]
    return unmatched_part(Lam, model.Gamma)


def disturbance_change(w: np.ndarray, Wf: np.ndarray | None = None) -> np.ndarray:
    """delta(k) = w(k+1) - Wf w(k) (K-1, r) of the disturbance model w(k+1) = Wf w(k) + delta(k)
    (docs/certificate.md; ``Wf`` (r, r), None: the identity of ``default_disturbance_model``) [N m]."""
    if Wf is None:
        return w[1:] - w[:-1]
    return w[1:] - w[:-1] @ np.asarray(Wf, dtype=float).T


def as_json(value):
    """A measurement or bound for metrics.json: a float (scalar form) or a list of floats (per joint)."""
    return float(value) if np.ndim(value) == 0 else np.asarray(value, dtype=float).tolist()


def disturbance_bounds(w: np.ndarray, Wf: np.ndarray | None = None, form: str = "scalar") -> dict:
    """wbar = max |w(k)|, dbar = max |delta(k)| (:func:`disturbance_change` with ``Wf``), measured: 2-norms
    (``form`` "scalar") or every component's max |.| (``form`` "per_joint", lists)."""
    steps = disturbance_change(w, Wf)
    return {"wbar_measured": as_json(measured_max(w, form)),
            "dbar_measured": as_json(measured_max(steps, form)),
            "dbar_measured_after_1s": as_json(measured_max(steps[100:], form)) if len(steps) > 100 else None}


def measured_bounds(log, model, Wf: np.ndarray | None = None, start: int = 0, form: str = "scalar",
                    reference: np.ndarray | None = None) -> dict:
    """max |w|, max |delta| = max |w(k+1) - Wf w(k)| (N m; ``Wf`` None: the identity, the PD run's
    default disturbance model; 2-norms or per joint, ``form``), max |e| of the unmatched part and, with
    the run's joint ``reference``, max |r| of the reference's (:func:`reference_mismatch`; state units)
    of one loop, over the transitions from sample ``start`` on (``dob.certify_from_s`` / T): the
    calibration's measurement, with the same equations as :func:`check_run`."""
    F, w = lumped_disturbance(log, model)
    out = disturbance_bounds(w[start:], Wf, form)
    out["ebar_measured"] = float(np.max(np.linalg.norm(unmatched_part(F[start:], model.Gamma), axis=1)))
    if reference is not None:
        r = reference_mismatch(reference, model, len(w))[start:]
        out["rbar_measured"] = float(np.max(np.linalg.norm(r, axis=1))) if len(r) else 0.0
    return out


def _quadratic(X: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Row-wise x' P x of the rows of X."""
    return np.einsum("ki,ij,kj->k", X, P, X)


def lyapunov_levels(xi: np.ndarray, w_tilde: np.ndarray, design) -> np.ndarray:
    """V(k) = xi' P1 xi + w~' P2 w~ per row."""
    return _quadratic(xi, design.P1) + _quadratic(w_tilde, design.P2)


def _c_reason(record: dict, design, form: str) -> str | None:
    """The reason of (c) when the run after entry left the design's bounds (None: it did not); per
    joint, the joints that left theirs."""
    w_run, d_run = record["wbar_after_entry"], record["dbar_after_entry"]
    if form == "scalar":
        if w_run > design.wbar or d_run > design.dbar:
            return (f"(c) after entry the run's lumped disturbance left the design bounds: max |w| = {w_run:.4g} "
                    f"(wbar {design.wbar:.4g}), max |delta| = {d_run:.4g} (dbar {design.dbar:.4g}) N m")
        return None
    parts = [f"joint {i}: max |w_{i}| = {w_run[i]:.4g} > wbar_{i} = {design.wbar[i]:.4g}"
             for i in exceeded(w_run, design.wbar)]
    parts += [f"joint {i}: max |delta_{i}| = {d_run[i]:.4g} > dbar_{i} = {design.dbar[i]:.4g}"
              for i in exceeded(d_run, design.dbar)]
    if not parts:
        return None
    return "(c) after entry the run's lumped disturbance left the design's per-joint bounds (N m): " + "; ".join(parts)


def _unmatched(record: dict, design, e: np.ndarray, r: np.ndarray, supplied: np.ndarray, after: slice,
               entered: bool) -> str | None:
    """Hypothesis (b) (module docstring) for the plant's unmatched part e (enters xi and, through the
    observer, w~ by -K3 e) and the reference's r (enters xi only): each is a design input when the design
    bounds it (``ebar``, ``rbar`` > 0) and the run stays within; the rest is the extra input
    x = (e + r, -K3 e) (the uncovered parts), and it holds when max |x|_Pbar <= UNMATCHED_FRACTION x the
    tolerance left at the bounds, or at every sample after entry sqrt(lam + supply(k)) + |x(k)|_Pbar <= 1.
    Records how it holds; returns the reason when it does not."""
    ebar, rbar = float(getattr(design, "ebar", 0.0)), float(getattr(design, "rbar", 0.0))
    # the statement needs the inputs within their bounds from the entry sample on, as w and delta in (c)
    # (whole-run maxima reported beside); without an entry, (a) fails and the whole run is used
    window = after if entered else slice(0, len(e))
    e_max, r_max = (float(np.max(np.linalg.norm(x[window], axis=1))) if len(x[window]) else 0.0 for x in (e, r))
    record.update(unmatched_F_max_after_entry=e_max, reference_unmatched_max_after_entry=r_max)
    covered_e = ebar > 0.0 and e_max <= ebar
    covered_r = rbar > 0.0 and r_max <= rbar
    ex = e * (0.0 if covered_e else 1.0) + r * (0.0 if covered_r else 1.0)   # what enters xi(k+1) beyond the inputs
    ew = -e @ design.K3.T * (0.0 if covered_e else 1.0)                         # and w~(k+1)
    level = np.sqrt(_quadratic(ex, design.P1) + _quadratic(ew, design.P2))
    mu_e, mu_r = float(getattr(design, "mu_e", 0.0)), float(getattr(design, "mu_r", 0.0))
    supplied = supplied + (mu_e * np.sum(e ** 2, axis=1) if covered_e else 0.0) \
        + (mu_r * np.sum(r ** 2, axis=1) if covered_r else 0.0)
    used = (design.lam + budget_use(design.wbar, design.mu_w) + budget_use(design.dbar, design.mu_d)
            + (ebar ** 2 * mu_e if covered_e else 0.0) + (rbar ** 2 * mu_r if covered_r else 0.0))
    tolerance = 1.0 - np.sqrt(max(0.0, used))
    step_slack = 1.0 - np.sqrt(design.lam + supplied) - level
    by_inputs = not np.any(level > 0.0)
    by_fraction = float(np.max(level[window], initial=0.0)) <= UNMATCHED_FRACTION * tolerance
    by_step = bool(np.all(step_slack[after] >= 0.0)) if entered else False
    record.update(ebar_design=ebar, rbar_design=rbar, unmatched_level_max=float(np.max(level[window], initial=0.0)),
                  unmatched_tolerance=float(tolerance))
    record["unmatched_check"] = ("design inputs: max |e| <= ebar, max |r| <= rbar" if by_inputs else
                                 "below the stated fraction of the design's tolerance" if by_fraction else
                                 "per-step condition with the run's own |w|, |delta|" if by_step else "failed")
    record["min_step_slack"] = float(np.min(step_slack[after])) if entered and len(step_slack[after]) else None
    if by_inputs or by_fraction or by_step:
        return None
    return (f"(b) the unmatched parts after entry (the plant's max |e| = {e_max:.3g}, design ebar {ebar:.3g}; "
            f"the reference's max |r| = {r_max:.3g}, design rbar {rbar:.3g}; Pbar-level "
            f"{record['unmatched_level_max']:.3g} vs {UNMATCHED_FRACTION:g} x tolerance {tolerance:.3g}) are not "
            f"covered and the per-step condition fails (min slack {record['min_step_slack']})")


def _errors(record: dict, xi: np.ndarray, V: np.ndarray, design, after: slice) -> str | None:
    """Hypothesis (d): V <= 1, |Cz xi| <= bound and |(Cz xi)_i| <= b_i after entry; the reason when not."""
    joint_error = np.abs(xi @ design.Cz.T)
    b = np.sqrt(np.einsum("ij,jk,ik->i", design.Cz, np.linalg.inv(design.P1), design.Cz))
    record["bound_per_joint"] = b.tolist()
    record["max_level_after_entry"] = float(np.max(V[after]))
    record["max_error_after_entry"] = float(np.max(np.linalg.norm(joint_error[after], axis=1)))
    record["max_error_after_entry_per_joint"] = np.max(joint_error[after], axis=0).tolist()
    outside = exceeded(record["max_error_after_entry_per_joint"], b)
    if record["max_level_after_entry"] > 1.0 or record["max_error_after_entry"] > design.bound or outside:
        return (f"(d) after entry the run leaves the ellipsoid (max V = {record['max_level_after_entry']:.4g}) "
                f"or the bound (max |Cz xi| = {record['max_error_after_entry']:.4g} > {design.bound:.4g}"
                + (f"; joints {outside} beyond their bounds b_i" if outside else "") + ")")
    return None


def check_run(log, reference: np.ndarray, t: np.ndarray, model, design, start_time: float = 0.0) -> dict:
    """The four hypotheses on the DOB loop ``log`` (``diagrams.results.metrics.JointLog``) of a run with
    joint reference ``reference`` (N, 2n) at times ``t`` [s], claimed from the first entry at or after
    ``start_time`` [s]; returns the JSON-ready record with ``reasons`` (empty when every hypothesis
    holds). The bounds are compared in the design's form (2-norms, or per joint: ``bound_form``)."""
    F, w = lumped_disturbance(log, model)                 # transitions k -> k+1, k = 0..K-1
    K = len(w)
    form = form_of(design.wbar)
    xi = (np.hstack([log.q, log.v]) - reference)[:K]       # xi_e(k)
    w_hat = log.disturbance_estimate[:K] @ np.linalg.pinv(design.Uf).T   # F_hat = Uf w_hat
    V = lyapunov_levels(xi, w_hat - w, design)
    delta = np.vstack([disturbance_change(w, design.Wf), np.zeros((1, w.shape[1]))])   # the last: no next sample
    # (b) the unmatched parts: the plant's e and the reference's r
    e = unmatched_part(F, design.Gamma)
    r = reference_mismatch(reference, model, K)
    # per step, with the run's own w(k), delta(k) (valid when (c) holds): w' diag(mu_w) w (mu_w |w|^2 when scalar)
    supplied = np.sum(w ** 2 * np.asarray(design.mu_w), axis=1) + np.sum(delta ** 2 * np.asarray(design.mu_d), axis=1)
    claimable = np.asarray(t)[:K] >= start_time - 1e-9      # samples at or after the declared claim start
    inside = np.flatnonzero((V <= 1.0) & claimable)
    entry = int(inside[0]) if len(inside) else None
    after = slice(entry if entry is not None else K, K)
    record = {"initial_level": float(V[0]), "initial_state_in_ellipsoid": bool(V[0] <= 1.0),
              "claim_start_s": float(start_time), "bound_form": form,
              "entry_sample": entry, "entry_time_s": None if entry is None else float(t[entry]),
              "unmatched_F_max": float(np.max(np.linalg.norm(e, axis=1))),
              "reference_unmatched_max": float(np.max(np.linalg.norm(r, axis=1))),
              "unmatched_fraction_allowed": UNMATCHED_FRACTION,
              "wbar_run": as_json(measured_max(w, form)), "dbar_run": as_json(measured_max(delta, form)),
              "wbar_design": as_json(design.wbar), "dbar_design": as_json(design.dbar)}
    reasons: list[str] = []
    if entry is None:
        low = float(np.min(V[claimable])) if np.any(claimable) else float("nan")
        reasons.append(f"(a) the state never enters the ellipsoid at or after {start_time:g} s (min V = {low:.4g} > 1)")
    else:
        # the statement needs the bounds from the entry sample on (the whole-run maxima are reported too)
        record["wbar_after_entry"] = as_json(measured_max(w[after], form))
        record["dbar_after_entry"] = as_json(measured_max(delta[after], form))
        reasons.append(_c_reason(record, design, form))
    reasons.append(_unmatched(record, design, e, r, supplied, after, entry is not None))
    if entry is not None:
        reasons.append(_errors(record, xi, V, design, after))
    record["reasons"] = [reason for reason in reasons if reason is not None]
    return record
