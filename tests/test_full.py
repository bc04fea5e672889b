"""The full cascade (Cartesian learning -> reference -> DOB -> continuous arm), default scenario."""
import math

import numpy as np
import pytest

import reference_dynamics as ref
from diagrams.config import DobConfig, EnvironmentConfig, ScenarioConfig
from diagrams.full import design_controller, nominal_model
from diagrams.simulate import run_full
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


def test_bounds_come_from_the_measured_disturbance(full_run):
    calibration = full_run.calibration
    assert calibration["source"] == "measured"
    w = independent_lumped_disturbance(full_run)
    wbar_measured = np.max(np.linalg.norm(w, axis=1))
    dbar_measured = np.max(np.linalg.norm(np.diff(w, axis=0), axis=1))
    design = full_run.design
    # the design's bounds cover what this very run measured, and are not inflated beyond the margin
    assert wbar_measured <= design.wbar and dbar_measured <= design.dbar
    margin = full_run.config.dob.margin
    assert design.wbar <= margin * 1.2 * wbar_measured
    assert design.dbar <= margin * 1.2 * max(dbar_measured, max(
        it["dbar_measured"] for it in calibration["iterations"]))


def test_dob_error_inside_certified_bound_after_5s(full_run):
    n_after = int(round(5.0 / 0.01))
    q_r = full_run.reference[:, :2]
    error = np.linalg.norm(full_run.loops["dob"].q - q_r, axis=1)[n_after:]
    certificate = full_run.design.verify()
    assert certificate.bound_recomputed == pytest.approx(full_run.design.bound, rel=1e-6)
    assert np.max(error) <= full_run.design.bound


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


def test_design_controller_matches_spec_expectation():
    """docs/theory.md §7 sets expectations: wbar = 1, dbar = 0.58, tau_max = 5 -> lam ~ 0.73, bound ~ 0.043 rad."""
    config = ScenarioConfig()
    design = design_controller(config, nominal_model(config), 1.0, 0.58)
    assert design.lam == pytest.approx(0.73, abs=0.03)
    assert design.bound == pytest.approx(0.043, rel=0.1)
