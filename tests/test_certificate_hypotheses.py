"""Each hypothesis of the run certificate (diagrams/results/certificate.py, docs/certificate.md) on a
synthetic run that violates exactly that one, and a run that satisfies all four.

The run is one joint (a unit-inertia double integrator sampled at T, gravity 0), built here sample by
sample from chosen signals: the lumped disturbance F(k) = Gamma w(k) + e(k) with w(k+1) = Wf w(k) +
delta(k) (Wf != I), the observer's estimate w_hat(k), the torque u(k) = -Kfb xi(k) - w_hat(k) (plus a
kick where a test wants one), and xi(k+1) = Phi xi + Gamma u + F. So every number the check reports
(entry sample, max |e|, max |w|, max |delta|, V, |Cz xi|) has an independent value here: the
signals the run was built from, V from P1, P2 by numpy. The "design" carries what ``check_run``
reads (P1, P2, Wf, Uf, Gamma, K3, lam, mu_w, mu_d, wbar, dbar, ebar, Cz, bound; K1 = -Kfb and
K2 = -pinv(Gamma), the gains the run is built with, and tau_max for the peak statement): its numbers are
chosen, not solved (the LMI's own certificate is tests/test_lmi*.py's subject).
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import scipy.linalg

from systems.lmi import LmiInfeasibleError

from diagrams.config import DobConfig, ScenarioConfig
from diagrams.results.metrics import FullResult, JointLog
from diagrams.results.certificate import check_run, measured_bounds
from diagrams.run.calibration import CalibrationTarget, run_calibrated

T = 0.01
N_SAMPLES = 400
PHI = np.array([[1.0, T], [0.0, 1.0]])
GAMMA = np.array([[0.5 * T * T], [T]])
WF = np.array([[0.9]])                        # not the identity: delta(k) = w(k+1) - 0.9 w(k)
# the unit vector orthogonal to range(Gamma): where the unmatched part e lives
E_DIRECTION = np.array([T, -0.5 * T * T]) / np.hypot(T, 0.5 * T * T)


def _feedback() -> np.ndarray:
    """A stabilising state feedback of the double integrator (SciPy's DARE, Q = diag(1e4, 1e2), R = 1)."""
    Q, R = np.diag([1e4, 1e2]), np.eye(1)
    P = scipy.linalg.solve_discrete_are(PHI, GAMMA, Q, R)
    return np.linalg.solve(R + GAMMA.T @ P @ GAMMA, GAMMA.T @ P @ PHI)


KFB = _feedback()
A_CL = PHI - GAMMA @ KFB


def make_design(ebar: float = 1e-4, scale: float = 2.0, K3: np.ndarray | None = None, wbar=0.5,
                dbar=0.1, rbar: float = 0.0) -> SimpleNamespace:
    """E = {xi' P1 xi + w~' P2 w~ <= 1}: P1 the closed loop's Lyapunov matrix (A' P A - P = -I) over
    ``scale``; wbar 0.5, dbar 0.1 N m (numbers: 2-norm bounds; 1-vectors: per-joint bounds); lam 0.9,
    mu_w = 0.08 / wbar^2, mu_d = 0.01 / dbar^2 (budget margin 0.01; with ``rbar`` > 0, mu_r = 0.005 /
    rbar^2 takes half of it); bound = sqrt(lambda_max(Cz P1^-1 Cz')) for Cz = [1 0] (docs/certificate.md)."""
    P1 = scipy.linalg.solve_discrete_lyapunov(A_CL.T, np.eye(2)) / scale
    P2 = np.array([[1.0]])
    Cz = np.array([[1.0, 0.0]])
    return SimpleNamespace(P1=P1, P2=P2, Wf=WF, Uf=GAMMA, Gamma=GAMMA, Phi=PHI, K1=-KFB, K2=-np.linalg.pinv(GAMMA),
                           tau_max=np.array([100.0]),
                           K3=np.zeros((1, 2)) if K3 is None else K3, lam=0.9, mu_w=0.08 / wbar ** 2,
                           mu_d=0.01 / np.asarray(dbar) ** 2, wbar=wbar, dbar=dbar, ebar=ebar, Cz=Cz,
                           rbar=rbar, mu_r=0.005 / rbar ** 2 if rbar > 0 else 0.0,
                           bound=float(np.sqrt(np.max(np.linalg.eigvalsh(Cz @ np.linalg.inv(P1) @ Cz.T)))))


MODEL = SimpleNamespace(Phi=PHI, Gamma=GAMMA, gravity_torque=lambda q: np.zeros(1))


def synthetic_run(xi0=(0.0, 0.0), w0: float = 0.1, delta=None, e: float = 1e-5, w_error: float = 0.0,
                  kick: tuple[int, float] | None = None, reference: np.ndarray | None = None):
    """(log, reference, t, signals) of the run of the module docstring: N_SAMPLES rows, the last
    torque row a repeat (as ``held_rows`` logs it). ``delta(k)`` (default 0.02 sin(0.05 k)) drives
    w(k+1) = Wf w(k) + delta(k); e(k) = ``e`` along E_DIRECTION; w_hat = w + ``w_error``; ``kick``
    (k, u) adds u [N m] to the torque of sample k. ``reference`` (N_SAMPLES, 2): the joint reference
    q_bar_r (default 0); the torque then carries the feed-forward -pinv(Gamma) Lambda(k), Lambda(k) =
    Phi q_bar_r(k) - q_bar_r(k+1) (eq. 53), and the plant runs in q_bar = xi + q_bar_r, so xi receives
    the part of Lambda outside range(Gamma), r(k) (``signals.r``)."""
    n = N_SAMPLES
    k = np.arange(n)
    delta = 0.02 * np.sin(0.05 * k) if delta is None else np.broadcast_to(delta, (n,)).astype(float)
    reference = np.zeros((n, 2)) if reference is None else np.asarray(reference, dtype=float)
    Lam = reference[:-1] @ PHI.T - reference[1:]
    w = np.empty(n)
    w[0] = w0
    for i in range(n - 1):
        w[i + 1] = WF[0, 0] * w[i] + delta[i]
    w_hat = w + w_error
    q_bar = np.zeros((n, 2))
    q_bar[0] = reference[0] + np.asarray(xi0)
    u = np.zeros(n)
    for i in range(n - 1):
        xi = q_bar[i] - reference[i]
        u[i] = (float(-(KFB @ xi)[0]) - w_hat[i] + (kick[1] if kick is not None and kick[0] == i else 0.0)
                - float((np.linalg.pinv(GAMMA) @ Lam[i])[0]))
        F = GAMMA[:, 0] * w[i] + e * E_DIRECTION
        q_bar[i + 1] = PHI @ q_bar[i] + GAMMA[:, 0] * u[i] + F
    u[-1] = u[-2]
    log = JointLog(q=q_bar[:, :1], v=q_bar[:, 1:], torque=u[:, None], disturbance_estimate=w_hat[:, None] @ GAMMA.T,
                   saturation=np.zeros((n, 1)), interaction=np.zeros((n, 1)))
    K = n - 2                                   # transitions the check sees (the last torque is a repeat)
    r = Lam[:K] - Lam[:K] @ (GAMMA @ np.linalg.pinv(GAMMA)).T
    signals = SimpleNamespace(xi=(q_bar - reference)[:K], w=w[:K], w_hat=w_hat[:K],
                              delta=w[1:K] - WF[0, 0] * w[:K - 1], e=e, K=K, r=r)
    return log, reference, k * T, signals


def levels(signals, design) -> np.ndarray:
    """V(k) = xi' P1 xi + w~' P2 w~ with numpy, w~ = w_hat - w."""
    xi, w_tilde = signals.xi, (signals.w_hat - signals.w)[:, None]
    return np.einsum("ki,ij,kj->k", xi, design.P1, xi) + np.einsum("ki,ij,kj->k", w_tilde, design.P2, w_tilde)


def letters(record: dict) -> list[str]:
    return [reason[:3] for reason in record["reasons"]]


def test_a_run_that_satisfies_every_hypothesis_is_certified_with_the_run_s_own_numbers():
    design = make_design()
    log, reference, t, s = synthetic_run(xi0=(0.001, 0.0))
    record = check_run(log, reference, t, MODEL, design)
    V = levels(s, design)
    assert np.max(V) <= 1.0 and V[0] <= 1.0                            # the premise: inside E throughout
    assert record["reasons"] == []
    assert record["initial_state_in_ellipsoid"] is True and record["entry_sample"] == 0
    # the reported numbers are the signals the run was built from (tolerance: the residual F of the
    # log is a difference of O(1e-2) rows, round-off ~1e-15 relative to |xi| ~ 1e-3)
    assert record["initial_level"] == pytest.approx(V[0], rel=1e-9)
    assert record["max_level_after_entry"] == pytest.approx(np.max(V), rel=1e-9)
    assert record["unmatched_F_max"] == pytest.approx(s.e, rel=1e-6)
    assert record["wbar_run"] == pytest.approx(np.max(np.abs(s.w)), rel=1e-9)
    assert record["dbar_run"] == pytest.approx(np.max(np.abs(s.delta)), rel=1e-6)
    assert record["max_error_after_entry"] == pytest.approx(np.max(np.abs(s.xi[:, 0])), rel=1e-9)
    assert record["unmatched_check"].startswith("design input")


def test_delta_is_w_next_minus_wf_w_in_the_certificate_and_in_the_calibration():
    """One equation: the calibration's measured dbar and the certificate's are both max |w(k+1) - Wf w(k)|;
    with Wf = 0.9 the plain difference w(k+1) - w(k) (what the calibration used) is another number."""
    design = make_design()
    log, reference, t, s = synthetic_run(xi0=(0.001, 0.0), w0=0.4)
    record = check_run(log, reference, t, MODEL, design)
    measured = measured_bounds(log, MODEL, design.Wf)
    expected = np.max(np.abs(s.delta))
    plain = np.max(np.abs(np.diff(s.w)))
    assert abs(plain - expected) > 0.01                                    # the premise: the two differ here
    assert record["dbar_run"] == pytest.approx(expected, rel=1e-6)
    assert measured["dbar_measured"] == pytest.approx(expected, rel=1e-6)
    assert measured["wbar_measured"] == pytest.approx(record["wbar_run"], rel=1e-12)
    assert measured["ebar_measured"] == pytest.approx(record["unmatched_F_max"], rel=1e-12)


def test_a_start_outside_the_ellipsoid_is_claimed_only_from_the_entry_sample():
    """(a) V(0) > 1 and the state enters later: certified from the entry sample, nothing before it."""
    design = make_design()
    log, reference, t, s = synthetic_run(xi0=(0.3, 0.0))
    V = levels(s, design)
    entry = int(np.flatnonzero(V <= 1.0)[0])
    assert V[0] > 1.0 and entry > 0 and np.max(V[entry:]) <= 1.0          # the premise
    record = check_run(log, reference, t, MODEL, design)
    assert record["initial_state_in_ellipsoid"] is False
    assert record["initial_level"] == pytest.approx(V[0], rel=1e-9)
    assert record["entry_sample"] == entry and record["entry_time_s"] == pytest.approx(entry * T, abs=1e-12)
    assert record["reasons"] == []
    assert np.max(np.abs(s.xi[:entry, 0])) > design.bound                  # outside the bound before entry


def test_a_state_that_never_enters_the_ellipsoid_is_not_certified_by_a():
    """(a) V(k) > 1 at every sample (the observer error w~ stays large): reason (a) alone, with min V."""
    design = make_design()
    log, reference, t, s = synthetic_run(xi0=(0.001, 0.0), w_error=1.5)
    V = levels(s, design)
    assert np.min(V) > 1.0                                                   # the premise
    record = check_run(log, reference, t, MODEL, design)
    assert record["entry_sample"] is None and record["initial_state_in_ellipsoid"] is False
    assert letters(record) == ["(a)"]
    assert f"{np.min(V):.4g}" in record["reasons"][0]


def test_an_unmatched_part_beyond_ebar_and_the_slack_fails_b():
    """(b) max |e| above the design's ebar, and its Pbar-level (through K3 e) above the step slack: the
    state itself stays inside E and the bound, w and delta inside theirs."""
    K3 = np.array([[1e4, 0.0]])
    design = make_design(ebar=1e-6, K3=K3)
    e = 1e-5
    log, reference, t, s = synthetic_run(xi0=(0.001, 0.0), e=e)
    V = levels(s, design)
    level = float(np.sqrt(e ** 2 * E_DIRECTION @ design.P1 @ E_DIRECTION + (K3 @ E_DIRECTION * e)[0] ** 2 * design.P2[0, 0]))
    slack = 1.0 - np.sqrt(design.lam)                    # the largest the per-step slack can be (w = delta = 0)
    assert np.max(V) <= 1.0 and e > design.ebar and level > slack             # the premise
    record = check_run(log, reference, t, MODEL, design)
    assert letters(record) == ["(b)"]
    assert record["unmatched_F_max"] == pytest.approx(e, rel=1e-6)
    assert record["unmatched_level_max"] == pytest.approx(level, rel=1e-6)
    assert record["unmatched_check"] == "failed" and record["min_step_slack"] < 0


def test_the_same_unmatched_part_without_the_k3_path_passes_b_by_the_step_condition():
    """The contrast of the test above: ebar 0 (no e input), K3 = 0, so |(e, -K3 e)|_Pbar is tiny and
    (b) holds by the fraction of the design's slack."""
    design = make_design(ebar=0.0)
    log, reference, t, _ = synthetic_run(xi0=(0.001, 0.0), e=1e-5)
    record = check_run(log, reference, t, MODEL, design)
    assert record["reasons"] == [] and record["unmatched_check"].startswith("below the stated fraction")


def test_a_disturbance_beyond_wbar_after_entry_fails_c():
    """(c) |w| reaches 0.9 > wbar = 0.5 (cancelled by the observer: the state stays inside E)."""
    design = make_design()
    log, reference, t, s = synthetic_run(xi0=(0.001, 0.0), w0=0.0, delta=0.09)
    V = levels(s, design)
    assert np.max(V) <= 1.0 and np.max(np.abs(s.w)) > design.wbar and np.max(np.abs(s.delta)) <= design.dbar
    record = check_run(log, reference, t, MODEL, design)
    assert letters(record) == ["(c)"]
    assert record["wbar_after_entry"] == pytest.approx(np.max(np.abs(s.w)), rel=1e-9)


def test_per_joint_bounds_are_checked_per_joint_and_the_reason_names_the_joint():
    """(c) with per-joint bounds (1-vectors): |w_0| beyond wbar_0 after entry; the reason names joint 0
    and the run's own max |w_0|."""
    design = make_design(wbar=np.array([0.05]), dbar=np.array([0.1]))
    log, reference, t, s = synthetic_run(xi0=(0.001, 0.0))
    record = check_run(log, reference, t, MODEL, design)
    assert letters(record) == ["(c)"] and record["bound_form"] == "per_joint"
    assert record["wbar_after_entry"] == pytest.approx([np.max(np.abs(s.w))], rel=1e-9)
    assert f"joint 0: max |w_0| = {np.max(np.abs(s.w)):.4g} > wbar_0 = 0.05" in record["reasons"][0]
    assert "delta_0" not in record["reasons"][0]                       # |delta| stayed within dbar_0
    design = make_design(wbar=np.array([1.0]), dbar=np.array([0.1]))
    assert check_run(log, reference, t, MODEL, design)["reasons"] == []


def test_the_reference_unmatched_part_fails_b_unless_the_design_bounds_it():
    """(b) counts r = (I - Gamma pinv(Gamma)) Lambda, the part of the reference term no torque can
    produce: a 0.5 rad, 8 Hz reference leaves max |r| 5.3e-3 per sample (recomputed here from the
    reference), its Pbar-level beats the per-step slack; a design with rbar = 1.25 x that covers it."""
    t = np.arange(N_SAMPLES) * T
    omega = 2 * np.pi * 8.0
    reference = np.stack([0.5 * np.sin(omega * t), 0.5 * omega * np.cos(omega * t)], axis=1)
    log, reference, t, s = synthetic_run(xi0=(0.001, 0.0), reference=reference)
    r_max = float(np.max(np.linalg.norm(s.r, axis=1)))
    record = check_run(log, reference, t, MODEL, make_design())
    assert letters(record) == ["(b)"] and record["min_step_slack"] < 0.0
    assert record["reference_unmatched_max"] == pytest.approx(r_max, rel=1e-9)
    assert np.max(levels(s, make_design())) <= 1.0                     # (d) still holds: only (b) fails
    covered = check_run(log, reference, t, MODEL, make_design(rbar=1.25 * r_max))
    assert covered["reasons"] == [] and covered["unmatched_check"].startswith("design inputs")


def test_the_unmatched_parts_are_needed_within_their_bounds_from_the_entry_sample_on():
    """(b) like (c): the statement needs |r| <= rbar from the entry sample on. An 8 Hz reference for the
    first second (max |r| 5.3e-3 per sample), then at rest: claimed from 1.5 s, a design with rbar
    1e-4 covers the run although the whole-run max |r| is 50 x rbar; claimed from 0 it does not."""
    t = np.arange(N_SAMPLES) * T
    omega = 2 * np.pi * 8.0
    moving = t < 1.0
    reference = np.stack([0.5 * np.sin(omega * t) * moving, 0.5 * omega * np.cos(omega * t) * moving], axis=1)
    log, reference, t, s = synthetic_run(xi0=(0.001, 0.0), reference=reference)
    r_norm = np.linalg.norm(s.r, axis=1)
    design = make_design(rbar=1e-4)
    record = check_run(log, reference, t, MODEL, design, start_time=1.5)
    entry = record["entry_sample"]
    assert entry is not None and entry >= 150 and np.max(r_norm[entry:]) <= 1e-4 < 0.02 * np.max(r_norm)  # premise
    assert record["reasons"] == [] and record["unmatched_check"].startswith("design inputs")
    assert record["reference_unmatched_max"] == pytest.approx(np.max(r_norm), rel=1e-9)       # whole run, reported
    assert record["reference_unmatched_max_after_entry"] == pytest.approx(np.max(r_norm[entry:]), abs=1e-15)
    from_start = check_run(log, reference, t, MODEL, design)
    assert from_start["entry_sample"] == 0 and "(b)" in letters(from_start)
    assert from_start["reference_unmatched_max_after_entry"] == pytest.approx(np.max(r_norm), rel=1e-9)


def test_a_run_that_leaves_the_ellipsoid_after_entry_fails_d():
    """(d) a torque kick at sample 200 (not a disturbance: F, w, delta, e unchanged) throws the state
    out of E and beyond the bound after it had entered at sample 0."""
    design = make_design()
    log, reference, t, s = synthetic_run(xi0=(0.001, 0.0), kick=(200, 2000.0))
    V = levels(s, design)
    assert V[0] <= 1.0 and np.max(V) > 1.0                                    # the premise
    record = check_run(log, reference, t, MODEL, design)
    assert letters(record) == ["(d)"]
    assert record["entry_sample"] == 0
    assert record["max_level_after_entry"] == pytest.approx(np.max(V), rel=1e-9)
    assert record["max_error_after_entry"] == pytest.approx(np.max(np.abs(s.xi[:, 0])), rel=1e-9)
    assert record["max_error_after_entry"] > design.bound


# ----------------------------------------------------------------------------------------------
# the calibration loop (diagrams/run/calibration.py) driven by a fake target on synthetic runs
# ----------------------------------------------------------------------------------------------
CALIBRATION = ScenarioConfig(duration=4.0, dob=DobConfig(margin=1.25, wbar_floor=0.0, dbar_floor=0.0))


def fake_target(runs: dict, feasible_up_to: float, inputs: tuple = ("e", "r")) -> tuple[CalibrationTarget, list]:
    """A :class:`CalibrationTarget` whose episodes are ``synthetic_run(**runs[kind])`` (kind "pd",
    "dob_0", "dob_1", ..., "certified", in call order) and whose design is :func:`make_design` at the
    requested bounds, infeasible (``LmiInfeasibleError``) when wbar > ``feasible_up_to``; ``inputs``:
    the unmatched parts the design takes (``CalibrationTarget.unmatched_inputs``). Returns the
    target and the list of the designs it made."""
    made, dob_calls = [], []

    def run_once(config, design, controllers, include_lqr, quiet, duration=None, label="", recording=None):
        if controllers == ("pd",):
            kind = "pd"
        elif label.startswith("calibration"):
            kind = f"dob_{len(dob_calls)}"
            dob_calls.append(label)
        else:
            kind = "certified"
        log, reference, t, _ = synthetic_run(**runs[kind])
        name = "pd" if kind == "pd" else "dob"
        return FullResult(config=config, cartesian=SimpleNamespace(t=t), reference=reference, loops={name: log},
                          design=design, model=MODEL, wall_s=0.0)

    def design(wbar, dbar, ebar, rbar: float = 0.0):
        if wbar > feasible_up_to:
            raise LmiInfeasibleError(f"wbar: infeasible above {feasible_up_to} (fake)")
        made.append(make_design(ebar=ebar, wbar=wbar, dbar=dbar, rbar=rbar))
        return made[-1]

    return CalibrationTarget(MODEL, run_once, design, unmatched_inputs=inputs), made


QUIET = dict(xi0=(0.001, 0.0))


def test_an_infeasible_redesign_keeps_the_first_design_and_reports_its_bounds_ebar_included():
    """PD run: max |w| 0.3, |e| 1e-5 -> design at wbar 0.375, ebar 1.25e-5. The DOB run measures
    |w| 0.45 and |e| 3e-5 (beyond both) -> redesign at 0.5625 / 3.75e-5, infeasible above wbar 0.4 at
    every candidate: the run keeps the first design, and the reported bounds are that design's."""
    runs = {"pd": dict(w0=0.3, e=1e-5, **QUIET), "dob_0": dict(w0=0.45, e=3e-5, **QUIET),
            "certified": dict(w0=0.3, e=1e-5, **QUIET)}
    target, made = fake_target(runs, feasible_up_to=0.4)
    result = run_calibrated(CALIBRATION, target, include_lqr=False)
    first = made[0]
    assert len(made) == 1 and result.design is first
    assert first.wbar == pytest.approx(1.25 * 0.3) and first.ebar == pytest.approx(1.25 * 1e-5, rel=1e-6)
    calibration = result.calibration
    assert (calibration["wbar"], calibration["dbar"], calibration["ebar"]) == (first.wbar, first.dbar, first.ebar)
    runs_made = [step["run"] for step in calibration["iterations"]]
    assert runs_made == ["pd_calibration", "dob_calibration_0", "infeasible_1"]
    infeasible = calibration["iterations"][-1]
    assert infeasible["infeasible_ebar"] == pytest.approx(1.25 * 3e-5, rel=1e-6)     # what was tried
    assert "infeasible" in calibration["calibration_warning"]
    # the calibration's DOB run exceeded the kept design: its flag says so, and so does the summary
    assert calibration["iterations"][1]["measured_within_design"] is False
    assert calibration["measured_within_design"] is False


def test_the_calibration_verdict_is_not_overwritten_by_the_certified_run():
    """The DOB calibration run stays within the design (flag True); the certified run then meets a
    disturbance beyond wbar: (c) fails on it. The calibration keeps its own True, the certified run's
    result is reported apart (certified_run_within_design False)."""
    runs = {"pd": dict(w0=0.3, e=1e-5, **QUIET), "dob_0": dict(w0=0.35, e=1e-5, **QUIET),
            "certified": dict(w0=0.9, e=1e-5, **QUIET)}
    target, made = fake_target(runs, feasible_up_to=10.0)
    result = run_calibrated(CALIBRATION, target, include_lqr=False)
    calibration = result.calibration
    assert [step["run"] for step in calibration["iterations"]] == ["pd_calibration", "dob_calibration_0"]
    assert calibration["iterations"][1]["measured_within_design"] is True
    assert calibration["measured_within_design"] is True
    assert calibration["certified_run_within_design"] is False
    assert result.metrics["certified"] is False
    assert [reason[:3] for reason in result.metrics["certificate_reasons"]] == ["(c)"]


def test_a_start_up_before_the_declared_claim_start_is_left_out_of_the_claim():
    """``dob.certify_from_s``: a burst of delta (0.5 N m, 5x dbar) in the first 50 samples fails (c) when
    the claim starts at the first entry (t = 0), and is left out when the claim is declared to start at
    0.6 s: entry is then the first sample at or after 0.6 s with V <= 1, and the bounds after entry are
    the run's own maxima from there (computed here from the signals the run was built from)."""
    design = make_design()
    delta = 0.02 * np.sin(0.05 * np.arange(N_SAMPLES))
    delta[10:50] += 0.5 * np.sign(np.sin(np.arange(40)))            # the start-up burst
    log, reference, t, s = synthetic_run(xi0=(0.001, 0.0), delta=delta, w0=0.0)
    from_zero = check_run(log, reference, t, MODEL, design)
    assert "(c)" in letters(from_zero) and from_zero["entry_sample"] == 0
    late = check_run(log, reference, t, MODEL, design, start_time=0.6)
    V = levels(s, design)
    entry = int(np.flatnonzero((V <= 1.0) & (t[:s.K] >= 0.6 - 1e-9))[0])
    assert late["entry_sample"] == entry >= 60 and late["claim_start_s"] == 0.6
    assert late["dbar_after_entry"] == pytest.approx(np.max(np.abs(s.delta[entry:])), rel=1e-6)
    assert late["wbar_after_entry"] == pytest.approx(np.max(np.abs(s.w[entry:])), rel=1e-9)
    assert late["dbar_run"] > 5 * design.dbar                         # the whole-run maximum is still reported
    assert late["reasons"] == [], late["reasons"]
    # the calibration measures over the same samples: from the claim start on
    measured = measured_bounds(log, MODEL, design.Wf, start=60)
    assert measured["dbar_measured"] == pytest.approx(np.max(np.abs(s.delta[60:])), rel=1e-6)


def test_a_target_that_takes_r_alone_is_designed_with_rbar_from_the_calibration_and_no_ebar():
    """An n-joint arm's target (``unmatched_inputs`` ("r",), diagrams.run.robot_run): the design gets
    rbar = dob.margin x the PD run's max |r| (a 2 Hz reference) and ebar 0 (e is checked on the run);
    the certified run's (b) covers r by the design input and e by the fraction of the slack."""
    t = np.arange(N_SAMPLES) * T
    omega = 2 * np.pi * 2.0
    reference = np.stack([0.02 * np.sin(omega * t), 0.02 * omega * np.cos(omega * t)], axis=1)
    runs = {kind: dict(reference=reference, w0=0.3, **QUIET) for kind in ("pd", "dob_0", "certified")}
    target, made = fake_target(runs, feasible_up_to=10.0, inputs=("r",))
    result = run_calibrated(CALIBRATION, target, include_lqr=False)
    r_max = float(np.max(np.linalg.norm(synthetic_run(**runs["pd"])[3].r, axis=1)))
    assert len(made) == 1 and [step["run"] for step in result.calibration["iterations"]] == [
        "pd_calibration", "dob_calibration_0"]
    assert r_max > 0 and made[0].rbar == pytest.approx(1.25 * r_max, rel=1e-9) and made[0].ebar == 0.0
    record = result.metrics["certificate"]
    assert record["rbar_design"] == made[0].rbar and record["ebar_design"] == 0.0
    assert result.metrics["certified"] is True, result.metrics.get("certificate_reasons")
    assert record["unmatched_check"].startswith("below the stated fraction")   # e left, r covered
    assert result.calibration["rbar"] == made[0].rbar and result.calibration["ebar"] == 0.0


def test_the_lumped_disturbances_gravity_rows_are_spongs_and_follow_the_logged_q():
    """``nominal_gravity`` (G_hat(q(k)) of a log, computed once per (model, q) and reused by the
    calibration's measurements, the hypotheses and the peak statement): every row equals the
    closed form (tests/reference_dynamics.py, Spong) to round-off (1e-12 N m); a second call returns
    the same numbers; another q (same shape, even the same array changed in place) gets its own
    rows, never the cached ones; the returned array is the caller's own (writing to it changes
    nothing cached)."""
    import reference_dynamics as ref
    from diagrams.results.certificate import nominal_gravity
    from systems.arm import ArmParameters
    from systems.nominal_model import nominal_model_from_arm

    params = ArmParameters()
    model = nominal_model_from_arm(params, 0.01)
    q = np.random.default_rng(3).uniform(-np.pi, np.pi, (50, 2))
    expected = np.array([ref.gravity_vector_2link(row, params) for row in q])
    first = nominal_gravity(model, q)
    assert np.max(np.abs(first - expected)) < 1e-12 and np.max(np.abs(expected)) > 1.0
    first[:] = 0.0
    assert np.max(np.abs(nominal_gravity(model, q) - expected)) < 1e-12
    q[7] += 0.3
    moved = nominal_gravity(model, q)
    assert np.max(np.abs(moved[7] - ref.gravity_vector_2link(q[7], params))) < 1e-12
    assert np.max(np.abs(moved[7] - expected[7])) > 1e-3
