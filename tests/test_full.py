"""The full cascade (Cartesian learning -> reference -> DOB -> continuous arm), default scenario."""
import dataclasses
import json
import math

import numpy as np
import pytest

import reference_dynamics as ref
from certificate_check import assert_certified, from_json, recheck_exported
from peak_oracle import recheck_peak
from diagrams.config import DobConfig, EnvironmentConfig, ScenarioConfig
from diagrams.wiring.full import design_controller, nominal_model
from diagrams.run.calibration import calibration_episode, run_full
from diagrams.run.replay import run_full_once
from systems.lmi import default_disturbance_model, design_dob_gains

DURATION = 20.0


@pytest.fixture(scope="module")
def full_run():
    return run_full(ScenarioConfig(duration=DURATION), quiet=True)


def independent_lumped_disturbance(result):
    """w(k) = pinv(Gamma) F(k) recomputed from the logs with the closed-form Spong model (not the
    library's lumped_disturbance): F = q_bar(k+1) - Phi q_bar(k) - Gamma (tau - G_hat(q) + J^T fe)."""
    config = result.config
    nominal = config.nominal_arm
    model = result.model
    log = result.loops["dob"]
    fe = result.cartesian.learned.force
    q_bar = np.hstack([log.q, log.v])
    w = []
    for k in range(len(log.q) - 2):
        q = log.q[k]
        G_hat = ref.gravity_vector_2link(q, nominal)
        J = ref.tip_jacobian_2link(q, config.arm.lengths)
        u = log.torque[k] - G_hat
        F = q_bar[k + 1] - model.Phi @ q_bar[k] - model.Gamma @ (u + J.T @ fe[k])
        w.append(np.linalg.pinv(model.Gamma) @ F)
    return np.array(w)


def test_no_nan_and_every_controller_logged(full_run):
    for name in ("dob", "no_dob", "pd"):
        log = full_run.loops[name]
        assert np.all(np.isfinite(log.q)) and np.all(np.isfinite(log.torque))
        assert log.q.shape == (int(round(DURATION / 0.01)) + 1, 2)


def test_bounds_come_from_another_episode(full_run):
    """wbar, dbar were measured on the calibration episode (another exploration seed), never on the
    certified run; they cover what this run measures (recomputed with the closed-form model)."""
    calibration = full_run.calibration
    assert calibration["source"] == "calibration"
    assert calibration["calibration_episode"]["exploration_seed"] != full_run.config.exploration.seed
    assert "another episode" in full_run.metrics["bounds_source"]
    last = [it for it in calibration["iterations"] if it["run"].startswith("dob_calibration")][-1]
    design = full_run.design
    # the certificate's bounds: the gains' own (2-norms) or the per-joint certificate's (dob.bound_form "auto")
    kept = [it for it in calibration["iterations"] if it["run"] == "per_joint_certificate"
            and it["kept"].startswith("per-joint")]
    source = kept[-1] if kept else last
    np.testing.assert_array_equal(np.asarray(design.wbar), np.asarray(source["wbar_design"]))
    np.testing.assert_array_equal(np.asarray(design.dbar), np.asarray(source["dbar_design"]))
    assert design.ebar == source["ebar_design"]
    w = independent_lumped_disturbance(full_run)
    per_joint = np.ndim(design.wbar) == 1
    wbar_run = np.max(np.abs(w), axis=0) if per_joint else np.max(np.linalg.norm(w, axis=1))
    dbar_run = np.max(np.abs(np.diff(w, axis=0)), axis=0) if per_joint else np.max(np.linalg.norm(np.diff(w, axis=0), axis=1))
    assert np.max(np.linalg.norm(w, axis=1)) != pytest.approx(last["wbar_measured"], rel=1e-6)   # another episode
    assert np.all(wbar_run <= design.wbar) and np.all(dbar_run <= design.dbar)
    margin = full_run.config.dob.margin
    measured = [it["wbar_measured_per_joint" if per_joint else "wbar_measured"] for it in calibration["iterations"]
                if ("wbar_measured_per_joint" if per_joint else "wbar_measured") in it]
    assert np.all(np.asarray(design.wbar) <= margin * np.max(np.asarray(measured), axis=0) * (1 + 1e-12))


def _levels(result):
    """V(k), |q - q_r|(k) and the unmatched |e(k)| from the logs with numpy and the closed-form model."""
    design, model, log = result.design, result.model, result.loops["dob"]
    nominal, fe = result.config.nominal_arm, result.cartesian.learned.force
    q_bar = np.hstack([log.q, log.v])
    xi = q_bar - result.reference
    K = len(log.q) - 2
    F = np.array([q_bar[k + 1] - model.Phi @ q_bar[k] - model.Gamma @ (
        log.torque[k] - ref.gravity_vector_2link(log.q[k], nominal)
        + ref.tip_jacobian_2link(log.q[k], result.config.arm.lengths).T @ fe[k]) for k in range(K)])
    w = F @ np.linalg.pinv(model.Gamma).T
    e = F - w @ model.Gamma.T
    w_tilde = log.disturbance_estimate[:K] @ np.linalg.pinv(design.Uf).T - w
    V = np.array([xi[k] @ design.P1 @ xi[k] + w_tilde[k] @ design.P2 @ w_tilde[k] for k in range(K)])
    return V, np.linalg.norm(xi[:K, :2], axis=1), np.linalg.norm(e, axis=1)


def test_certificate_hypotheses_hold_on_the_default_run(full_run):
    """(a)-(d) recomputed from the logs: inside E from the first sample, the unmatched part within
    the design's ebar, and the whole run inside E and inside the bound."""
    metrics, design = full_run.metrics, full_run.design
    V, error, e = _levels(full_run)
    assert metrics["certified"] is True and "certificate_reasons" not in metrics
    assert metrics["initial_state_in_ellipsoid"] is bool(V[0] <= 1) is True
    assert metrics["entry_time_s"] == 0.0
    assert metrics["unmatched_F_max"] == pytest.approx(np.max(e), rel=1e-6)
    assert 0 < np.max(e) <= design.ebar
    assert np.max(V) <= 1.0
    assert np.max(error) <= design.bound == metrics["certified_bound"]


def test_exported_certificate_rechecked_with_numpy(full_run):
    """The run's own dob_design.json, re-checked from the JSON alone: every vertex LMI, the budget
    with the unmatched inputs (e and the reference's r), the linear-region margins, the bound; and its
    peak statement (every LP, the tail, the peak) with numpy and SciPy alone, certified on this run."""
    data = json.loads(json.dumps(full_run.design.to_json_dict()))
    exported = from_json(data)
    assert exported.ebar > 0 and exported.mu_e > 0 and exported.rbar > 0 and exported.mu_r > 0
    c = assert_certified(exported)
    assert c["bound"] == pytest.approx(exported.bound, rel=1e-6)
    assert recheck_exported(data) == []
    peak = full_run.metrics["peak"]
    assert peak["certified"] is True and peak["reasons"] == []
    assert recheck_peak({**data, "peak": peak["statement"]}) == []
    assert all(t <= b for t, b in zip(peak["tight_per_joint"], peak["ellipsoid_per_joint"]))


def _short(**changes) -> ScenarioConfig:
    """3 s of the default scenario with a-priori bounds (no calibration runs); rbar 6e-4 rad bounds the
    reference's unmatched part r (measured: max |r| 4.8e-4 at the start of this episode, hypothesis (b))."""
    base = ScenarioConfig(duration=3.0, dob=DobConfig(wbar=0.37, dbar=0.126, rbar=6e-4))
    return dataclasses.replace(base, **changes)


def test_large_initial_error_claims_the_bound_only_from_entry():
    base = _short()
    config = _short(arm=dataclasses.replace(base.arm, q0=(base.arm.q0[0] + 0.05, base.arm.q0[1])))
    result = run_full(config, controllers=("dob",), include_lqr=False)
    metrics = result.metrics
    V, error, _ = _levels(result)
    assert metrics["initial_state_in_ellipsoid"] is False and V[0] > 1
    entry = int(np.flatnonzero(V <= 1)[0])
    assert metrics["entry_time_s"] == pytest.approx(entry * config.T) and entry > 0
    assert np.max(error[:entry]) > result.design.bound        # nothing claimed there
    assert metrics["certified"] is True and np.max(V[entry:]) <= 1 and np.max(error[entry:]) <= result.design.bound


def test_bounds_below_the_disturbance_are_reported_uncertified():
    """A-priori bounds the run exceeds: hypothesis (c) fails, the run says so and claims no bound."""
    result = run_full(_short(dob=DobConfig(wbar=0.1, dbar=0.02)), controllers=("dob",), include_lqr=False)
    metrics = result.metrics
    assert metrics["certified"] is False and metrics["certified_bound"] is None
    assert metrics["uncertified_design_bound"] == result.design.bound
    assert any(reason.startswith("(c)") and "wbar 0.1" in reason for reason in metrics["certificate_reasons"])
    assert metrics["bounds_source"].startswith("a-priori")


def test_dob_beats_no_dob_and_pd(full_run):
    n_after = int(round(5.0 / 0.01))
    q_r = full_run.reference[:, :2]
    rms = {name: math.sqrt(np.mean(np.sum((log.q - q_r) ** 2, axis=1)[n_after:]))
           for name, log in full_run.loops.items()}
    assert rms["dob"] <= rms["no_dob"] / 2.5
    assert rms["dob"] < rms["pd"]
    assert full_run.metrics["rms_error_after_5s"]["dob"] == pytest.approx(rms["dob"], rel=1e-12)


def test_reference_is_ik_of_smoothed_environment(full_run):
    """q_r(k) = IK(p_rest + y(k)): forward kinematics of the logged reference is the smoothed x."""
    config = full_run.config
    p = np.array([ref.tip_position_2link(q, config.nominal_arm.lengths) for q in full_run.reference[:, :2]])
    y = p - np.asarray(config.p_rest)
    x = full_run.cartesian.learned.position
    a = math.exp(-2 * math.pi * config.reference_filter_hz * config.T)
    y1 = y2 = np.zeros(2)
    for k in range(1, len(x)):
        y1 = a * y1 + (1 - a) * x[k]
        y2 = a * y2 + (1 - a) * y1
        np.testing.assert_allclose(y[k], y2, atol=1e-10)


@pytest.mark.parametrize("make, match", [
    (lambda: ScenarioConfig(environment=EnvironmentConfig(p_rest=(0.45, 0.0))), "environment.x0"),
    (lambda: DobConfig(tau_max=0.0), "tau_max"),
    (lambda: DobConfig(tau_max=-1.0), "tau_max"),
    (lambda: ScenarioConfig(reference_filter_hz=-1.0), "reference_filter_hz"),
])
def test_bad_scenario_input(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_lmi_bad_input_names_parameter():
    config = ScenarioConfig()
    model = nominal_model(config)
    Wf, Uf, K2, V2, K3 = default_disturbance_model(model.Gamma)
    with pytest.raises(ValueError, match="dbar"):   # Wf = I is not Schur: mismatch bound required
        design_dob_gains(model.Phi, model.Gamma, Wf, Uf, K2, V2, tau_max=5.0, wbar=0.5, dbar=None)
    with pytest.raises(ValueError, match="tau_max"):
        design_dob_gains(model.Phi, model.Gamma, Wf, Uf, K2, V2, tau_max=0.0, wbar=0.5, dbar=0.1)
    with pytest.raises(ValueError, match="Gamma"):
        design_dob_gains(model.Phi, model.Gamma[:3], Wf, Uf, K2, V2, tau_max=5.0, wbar=0.5, dbar=0.1)
    with pytest.raises(ValueError, match="K2"):
        design_dob_gains(model.Phi, model.Gamma, Wf, Uf, K2.T, V2, tau_max=5.0, wbar=0.5, dbar=0.1)


def test_design_bound_grows_with_the_disturbance_bounds():
    """The certified bound is the largest |q - q_r| on E: recomputed from P1, and larger bounds on w
    give a larger ellipsoid."""
    config = ScenarioConfig()
    model = nominal_model(config)
    small, large = (design_controller(config, model, wbar, dbar) for wbar, dbar in ((0.4, 0.15), (1.0, 0.58)))
    for design in (small, large):
        assert_certified(design)
        Q1 = np.linalg.inv(design.P1)
        assert design.bound == pytest.approx(math.sqrt(np.max(np.linalg.eigvalsh(Q1[:2, :2]))), rel=1e-9)
    assert small.bound < large.bound


def test_too_quiet_calibration_is_reported_uncertified():
    """Bounds from 0.3 s of calibration (no floors, no redesign) miss the disturbance of the run:
    the run says which hypothesis failed."""
    config = _short(duration=4.0, dob=DobConfig(calibration_duration=0.3, wbar_floor=0.0, dbar_floor=0.0,
                                                bound_form="scalar"))
    result = run_full(config, controllers=("dob",), include_lqr=False, max_redesigns=0)
    metrics = result.metrics
    assert metrics["bounds_source"].startswith("calibration on another episode")
    assert metrics["certified"] is False and metrics["certified_bound"] is None
    assert any(reason.startswith("(c)") for reason in metrics["certificate_reasons"]), metrics["certificate_reasons"]
    # the calibration's verdict is whether its own last DOB run stayed within the kept design's bounds
    # (whether the 0.3 s run does depends on the gains; the certified run's (c) above does not), and it
    # warns exactly when it did not
    calibration = result.calibration
    assert calibration["measured_within_design"] is _calibration_verdict(config, result)
    assert ("calibration_warning" in calibration) == (calibration["measured_within_design"] is False)
    assert calibration["certified_run_within_design"] is False


def _calibration_verdict(config: ScenarioConfig, result) -> bool:
    """The DOB calibration run again (its episode, the kept design; live where the calibration replayed
    its recording: the same joint logs to 1e-9 relative, tests/test_replay.py) and measured here with the
    closed-form model: from its first sample inside the ellipsoid on, max |w| <= wbar and max |delta| <=
    dbar, and max |e| <= ebar (docs/certificate.md (c), (b)). Its numbers must be those the calibration
    recorded, to 1e-9 relative (the closed-form model's and the replay's round-off; measured: 1e-13)."""
    design, recorded = result.design, result.calibration["iterations"][-1]
    assert recorded["run"] == "dob_calibration_0"            # max_redesigns=0: the one DOB calibration run
    episode = run_full_once(calibration_episode(config), design, result.model, ("dob",), include_lqr=False,
                            duration=config.dob.calibration_duration)
    V, _, e = _levels(episode)
    w = independent_lumped_disturbance(episode)
    entry = int(np.flatnonzero(V <= 1.0)[0])
    wbar = np.max(np.linalg.norm(w[entry:], axis=1))
    dbar = np.max(np.linalg.norm(w[entry + 1:] - w[entry:-1] @ design.Wf.T, axis=1))
    ebar = np.max(e)
    assert recorded["entry_sample"] == entry
    assert (recorded["wbar_measured"], recorded["dbar_measured"], recorded["ebar_measured"]) == pytest.approx(
        (wbar, dbar, ebar), rel=1e-9)
    # the reference's unmatched part r = (I - Gamma pinv(Gamma)) (Phi q_bar_r(k) - q_bar_r(k+1)), from the claim start
    Lam = episode.reference[:-1] @ result.model.Phi.T - episode.reference[1:]
    r = Lam - Lam @ np.linalg.pinv(result.model.Gamma).T @ result.model.Gamma.T
    rbar = np.max(np.linalg.norm(r[:len(w)], axis=1))
    assert recorded["rbar_measured"] == pytest.approx(rbar, rel=1e-9)
    return bool(wbar <= design.wbar and dbar <= design.dbar and ebar <= design.ebar and rbar <= design.rbar)
