"""LMI design of the bounded DOB (Section 5, corrected per docs/theory.md §7) and the errata E6-E10.

Every certificate is re-checked here with numpy eigenvalues computed from the design's fields
(never from the library's own assembly, never from the solver status), plus a seeded simulation of
the saturated closed loop from the boundary of the certificate ellipsoid.
"""
from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from systems.arm import ArmParameters
from systems.lmi import (
    CertificateError,
    LmiInfeasibleError,
    default_disturbance_model,
    design_dob_gains,
    saturation_vertices,
    theorem_5_1,
)
from systems.nominal_model import nominal_model_from_arm, paper_preset
from certificate_check import assert_certified, independent_check, recheck_exported, rho

T = 0.01
WBAR, DBAR, TAU_MAX = 1.0, 0.58, 5.0   # design inputs of these tests (a feasible pair for tau_max = 5 N m)


def simulate_from_boundary(d, seed: int, n_starts: int = 40, steps: int = 150) -> tuple[float, float]:
    """Saturated closed loop (the real sat, not the convex hull) from points on the boundary of E.

    xi+ = Phi xi + Gamma sat(K1 xi + K2 Uf (w + w~)) + Uf w, w~+ = (Wf + K3 Uf) w~ - delta,
    w+ = Wf w + delta, with |w| <= wbar, |delta| <= dbar (w: random walk projected on the ball,
    Wf = I). Returns the max Lyapunov level and the max |Cz xi| seen.
    """
    rng = np.random.default_rng(seed)
    N, n = d.Gamma.shape
    r = d.Uf.shape[1]
    P = np.block([[d.P1, np.zeros((N, r))], [np.zeros((r, N)), d.P2]])
    L = np.linalg.cholesky(np.linalg.inv(P))
    worst_level, worst_error = 0.0, 0.0
    observer = d.Wf + d.K3 @ d.Uf
    for _ in range(n_starts):
        direction = rng.normal(size=N + r)
        z = L @ (direction / np.linalg.norm(direction))        # z' P z = 1
        xi, wt = z[:N], z[N:]
        w = rng.normal(size=r)
        w *= d.wbar * rng.uniform() / np.linalg.norm(w)
        for _ in range(steps):
            u = np.clip(d.K1 @ xi + d.K2 @ d.Uf @ (w + wt), -d.tau_max, d.tau_max)
            xi = d.Phi @ xi + d.Gamma @ u + d.Uf @ w
            step = rng.normal(size=r)
            step *= d.dbar * rng.uniform() / np.linalg.norm(step)
            w_next = w + step
            if np.linalg.norm(w_next) > d.wbar:
                w_next *= d.wbar / np.linalg.norm(w_next)
            delta = w_next - d.Wf @ w
            wt = observer @ wt - delta
            w = w_next
            worst_level = max(worst_level, float(xi @ d.P1 @ xi + wt @ d.P2 @ wt))
            worst_error = max(worst_error, float(np.linalg.norm(d.Cz @ xi)))
    return worst_level, worst_error


# ---------------------------------------------------------------------------------------------
# fixtures
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def arm_model():
    return nominal_model_from_arm(ArmParameters(), T)


@pytest.fixture(scope="module")
def arm_design(arm_model):
    Wf, Uf, K2, V2, _ = default_disturbance_model(arm_model.Gamma)
    return design_dob_gains(arm_model.Phi, arm_model.Gamma, Wf, Uf, K2, V2, TAU_MAX, WBAR, DBAR)


@pytest.fixture(scope="module")
def paper_design():
    """Paper Phi_hat, Gamma_hat with the project's disturbance model (docs/theory.md §6: Wf = I2, Uf = Gamma_hat,
    K2 = V2 = -pinv(Gamma_hat), observer pole 0.5); with the paper's own Wf (spectral radius 1.82)
    no bounded w exists, so the paper's exosystem cannot be certified."""
    preset = paper_preset()
    Wf, Uf, K2, V2, _ = default_disturbance_model(preset.Gamma)
    return design_dob_gains(preset.Phi, preset.Gamma, Wf, Uf, K2, V2, TAU_MAX, WBAR, DBAR)


# ---------------------------------------------------------------------------------------------
# corrected design
# ---------------------------------------------------------------------------------------------
def test_arm_design_feasible_and_certified(arm_design):
    d = arm_design
    c = assert_certified(d)
    cert = d.verify()
    assert cert.passed and cert.n_vertices == 4
    assert cert.worst_lmi_margin > 0 and cert.max_lmi_eigenvalue < 0
    assert min(cert.dissipation_margins) > 0
    # the line search's lam is a minimiser: designs at a fixed lam on either side are not better
    Wf, Uf, K2, V2, _ = default_disturbance_model(d.Gamma)
    for other in (d.lam - 0.05, d.lam + 0.05):
        fixed = design_dob_gains(d.Phi, d.Gamma, Wf, Uf, K2, V2, TAU_MAX, WBAR, DBAR, lam=other)
        # 0.02: the rule's lam is within ~1e-3 of the minimiser and its selection keeps the bound within
        # 0.05 % (polish_slack 1e-3) of the optimum at that lam; measured: lam -+ 0.05 are 5.6 % and 6.0 % worse
        assert fixed.bound >= d.bound * (1 - 0.02), (other, fixed.bound, d.bound)
    print(f"\narm design: lam {d.lam:.3f}, bound {d.bound:.4f} rad, {d.solve_time_s:.2f} s, "
          f"{d.n_solves} solves, worst LMI eig {min(c['lmi_min']):.2e}, max vertex rho {max(c['vertex_rho']):.3f}")


def test_unmatched_input_is_part_of_the_certificate(arm_model, arm_design):
    """ebar > 0: e enters as a bounded input (xi += e, w~ -= K3 e); the independent check includes
    its row and column, and tolerating it costs a larger bound."""
    Wf, Uf, K2, V2, _ = default_disturbance_model(arm_model.Gamma)
    d = design_dob_gains(arm_model.Phi, arm_model.Gamma, Wf, Uf, K2, V2, TAU_MAX, WBAR, DBAR, ebar=1e-4)
    c = assert_certified(d)
    assert d.mu_e > 0 and d.ebar == 1e-4 and c["budget"] >= -1e-12
    assert d.bound > arm_design.bound
    # the same gains do not certify a 100x larger unmatched input with the design's weights
    broken = dataclasses.replace(d, ebar=1e-2)
    assert independent_check(broken)["budget"] < 0
    with pytest.raises(CertificateError, match="budget"):
        broken.verify()


def test_arm_design_survives_the_saturated_simulation(arm_design):
    level, error = simulate_from_boundary(arm_design, seed=1)
    assert level <= 1.0 + 1e-9
    assert error <= arm_design.bound * (1 + 1e-9)


def test_arm_design_larger_tau_max_gives_smaller_bound(arm_model, arm_design):
    Wf, Uf, K2, V2, _ = default_disturbance_model(arm_model.Gamma)
    d10 = design_dob_gains(arm_model.Phi, arm_model.Gamma, Wf, Uf, K2, V2, 10.0, WBAR, DBAR)
    assert_certified(d10)
    assert d10.bound < arm_design.bound   # docs/theory.md: 0.017 vs 0.043 rad


def test_paper_data_design_feasible_and_certified(paper_design):
    assert_certified(paper_design)
    paper_design.verify()
    level, error = simulate_from_boundary(paper_design, seed=2)
    assert level <= 1.0 + 1e-9 and error <= paper_design.bound * (1 + 1e-9)


def test_joint_observer_design_and_initial_errors(arm_model):
    Wf, Uf, K2, V2, _ = default_disturbance_model(arm_model.Gamma)
    d = design_dob_gains(arm_model.Phi, arm_model.Gamma, Wf, Uf, K2, V2, TAU_MAX, WBAR, DBAR, K3="joint", lam=0.74)
    assert d.k3_mode == "joint"
    assert_certified(d)
    xi0 = np.array([0.01, -0.01, 0.0, 0.0])
    wt0 = np.array([-0.3, 0.2])
    d0 = design_dob_gains(arm_model.Phi, arm_model.Gamma, Wf, Uf, K2, V2, TAU_MAX, WBAR, DBAR,
                          initial_errors=[np.concatenate([xi0, wt0])], lam=0.74)
    assert_certified(d0)
    assert xi0 @ d0.P1 @ xi0 + wt0 @ d0.P2 @ wt0 <= 1.0 + 1e-9


def test_broken_certificate_fails_verify(arm_design):
    broken = dataclasses.replace(arm_design, K1=np.asarray(arm_design.K1) * 1.3)
    assert min(independent_check(broken)["lmi_min"]) < 0
    with pytest.raises(CertificateError, match="vertex LMI"):
        broken.verify()
    shrunk = dataclasses.replace(arm_design, P1=np.asarray(arm_design.P1) * 0.5)   # ellipsoid too big
    with pytest.raises(CertificateError, match="linear region|budget|vertex"):
        shrunk.verify()


def test_json_dict_round_trip(arm_design):
    data = json.loads(json.dumps(arm_design.to_json_dict()))
    for key in ("Phi", "Gamma", "Wf", "Uf", "K1", "K2", "K3", "V1", "V2", "P1", "P2", "Cz", "tau_max"):
        np.testing.assert_allclose(np.array(data[key]), np.asarray(getattr(arm_design, key)), rtol=0, atol=0)
    for key in ("lam", "mu_w", "mu_d", "wbar", "dbar", "bound"):
        assert data[key] == getattr(arm_design, key)


def test_exported_vertex_certificate_rechecks(arm_design):
    """The exported dict (dob_design.json) re-checked completely from the JSON alone."""
    exported = json.loads(json.dumps(arm_design.to_json_dict()))
    assert exported["certificate"] == "vertex" and recheck_exported(exported) == []


@pytest.mark.parametrize("key, change, word", [
    ("tau_max", lambda v: 0.5 * v, "region"),
    ("bound", lambda v: v / 10.0, "bound"),
    ("K1", lambda v: 1.3 * v, "vertex LMI"),
    ("V1", lambda v: 1.3 * v, "vertex LMI|region"),
    ("P1", lambda v: 0.5 * v, "vertex LMI|region|budget"),
    ("P2", lambda v: -v, "P2 not positive"),
    ("lam", lambda v: 1.0, "lam"),
    ("mu_w", lambda v: 0.0, "mu_w"),
    ("dbar", lambda v: 10.0 * v, "budget"),
    ("K3", lambda v: 0.0 * v, "observer|vertex LMI"),
])
def test_any_single_mutated_vertex_field_fails_the_recheck(arm_design, key, change, word):
    import copy
    import re

    exported = json.loads(json.dumps(arm_design.to_json_dict()))
    mutated = copy.deepcopy(exported)
    value = mutated[key]
    mutated[key] = change(np.asarray(value, dtype=float)).tolist() if isinstance(value, list) else change(value)
    failures = recheck_exported(mutated)
    assert failures and any(re.search(word, f) for f in failures), failures


def test_default_disturbance_model(arm_model):
    Gamma = arm_model.Gamma
    Wf, Uf, K2, V2, K3 = default_disturbance_model(Gamma)
    np.testing.assert_array_equal(Wf, np.eye(2))
    np.testing.assert_array_equal(Uf, Gamma)
    np.testing.assert_allclose(K2, -np.linalg.pinv(Gamma))
    np.testing.assert_allclose(V2, K2)
    np.testing.assert_allclose(K3, -0.5 * np.linalg.pinv(Gamma), rtol=1e-10)
    np.testing.assert_allclose(Wf + K3 @ Uf, 0.5 * np.eye(2), atol=1e-12)
    _, _, _, _, K3b = default_disturbance_model(Gamma, observer_pole=0.2)
    np.testing.assert_allclose(Wf + K3b @ Uf, 0.2 * np.eye(2), atol=1e-12)


# ---------------------------------------------------------------------------------------------
# errata
# ---------------------------------------------------------------------------------------------
def test_erratum_E7_theorem_5_1_as_printed_is_infeasible():
    preset = paper_preset()
    result = theorem_5_1(preset.Phi, preset.Gamma, preset.Wf, preset.Uf, preset.K2, preset.V2)
    print(f"\nE7: theorem 5.1 on the paper data: feasible={result.feasible}, {result.solution_result}")
    assert result.feasible is False
    assert "Infeasible" in result.solution_result
    assert result.zero_block_size == 4 and result.n_vertices == 4


def test_erratum_E7_also_on_the_arm_model(arm_model):
    Wf, Uf, K2, V2, _ = default_disturbance_model(arm_model.Gamma)
    assert theorem_5_1(arm_model.Phi, arm_model.Gamma, Wf, Uf, K2, V2).feasible is False


def test_erratum_E9_paper_K1_unstable_on_paper_model(arm_model):
    preset = paper_preset()
    radius = rho(preset.Phi + preset.Gamma @ preset.K1)
    print(f"\nE9: rho(Phi_hat + Gamma_hat K1) = {radius:.2f} (paper model), "
          f"{rho(arm_model.Phi + arm_model.Gamma @ preset.K1):.3f} (arm ZOH)")
    assert radius > 1.0                   # docs/theory.md: 56.7


def test_errata_E8_E9_paper_exosystem_and_observer_unstable():
    preset = paper_preset()
    rho_w = rho(preset.Wf)
    rho_obs = rho(preset.Wf + preset.K3 @ preset.Uf)
    print(f"\nE8: rho(Wf) = {rho_w:.3f}; E9: rho(Wf + K3 Uf) = {rho_obs:.3f}")
    assert rho_w > 1.0 and rho_obs > 1.0  # docs/theory.md: 1.82, 1.93


def test_erratum_E6_two_to_the_n_vertices():
    for n in (1, 2, 3, 4):
        vertices = saturation_vertices(n)
        assert len(vertices) == 2**n
        assert len({tuple(np.diag(D)) for D in vertices}) == 2**n
    assert len(saturation_vertices(3)) == 8 != 2 * 3


def test_erratum_E6_three_link_design_uses_eight_vertices():
    params3 = ArmParameters(masses=(1.0, 1.0, 1.0), lengths=(0.2, 0.2, 0.2), com_distances=(0.1, 0.1, 0.1),
                            inertias=(0.003, 0.003, 0.003), q0=(math.pi / 3, math.pi / 3, math.pi / 3))
    model3 = nominal_model_from_arm(params3, T)
    Wf, Uf, K2, V2, _ = default_disturbance_model(model3.Gamma)
    d = design_dob_gains(model3.Phi, model3.Gamma, Wf, Uf, K2, V2, TAU_MAX, WBAR, DBAR, lam=0.74)
    c = assert_certified(d)
    assert c["n_vertices"] == 8 and d.verify().n_vertices == 8 and len(d.verify().vertex_spectral_radii) == 8


# ---------------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def data(arm_model):
    Wf, Uf, K2, V2, _ = default_disturbance_model(arm_model.Gamma)
    return dict(Phi=arm_model.Phi, Gamma=arm_model.Gamma, Wf=Wf, Uf=Uf, K2=K2, V2=V2,
                tau_max=TAU_MAX, wbar=WBAR, dbar=DBAR)


@pytest.mark.parametrize(
    "change, word",
    [
        (dict(tau_max=0.0), "tau_max"),
        (dict(tau_max=-1.0), "tau_max"),
        (dict(tau_max=[5.0, 5.0, 5.0]), "tau_max"),
        (dict(wbar=0.0), "wbar"),
        (dict(dbar=-0.1), "dbar"),
        (dict(Phi=np.zeros((4, 3))), "Phi"),
        (dict(Phi=np.eye(3)), "Gamma.*like Phi"),
        (dict(Gamma=np.zeros((4, 3))), "K2"),
        (dict(Gamma=np.zeros((3, 2))), "Gamma"),
        (dict(Uf=np.zeros((4, 3))), "Uf"),
        (dict(K2=np.zeros((4, 2))), "K2"),
        (dict(V2=np.zeros((2, 3))), "V2"),
        (dict(Phi=np.full((4, 4), np.nan)), "Phi"),
        (dict(Wf=np.array([[np.inf, 0], [0, 1]])), "Wf"),
        (dict(Cz=np.eye(3)), "Cz"),
        (dict(solver="mosek"), "solver"),
        (dict(K3="deadbeat"), "K3"),
        (dict(lam=1.0), "lam"),
    ],
)
def test_bad_input_names_the_parameter(data, change, word):
    with pytest.raises(ValueError, match=word):
        design_dob_gains(**{**data, **change})


def test_tau_max_tiny_versus_wbar_is_infeasible(data):
    with pytest.raises(LmiInfeasibleError, match="tau_max.*wbar"):
        design_dob_gains(**{**data, "tau_max": 0.5})


def test_infeasible_lmi_raises_with_the_data(data):
    with pytest.raises(LmiInfeasibleError, match="infeasible for every lam"):
        design_dob_gains(**{**data, "tau_max": 1.5})


def test_unstable_fixed_observer_is_rejected(data):
    with pytest.raises(LmiInfeasibleError, match="K3"):
        design_dob_gains(**data, K3=np.zeros((2, 4)))          # Wf + 0 = I: not stable


def test_uf_identity_on_the_arm_is_infeasible(arm_model):
    """docs/theory.md §6: with Uf = I4 one norm bound treats the position part of F as large as the velocity
    part; at wbar = 1 N m, dbar = 0.58 the LMI is infeasible (why the default is Uf = Gamma_hat)."""
    K = np.hstack([np.zeros((2, 2)), -np.linalg.pinv(arm_model.Gamma[2:])])
    with pytest.raises(LmiInfeasibleError, match="infeasible"):
        design_dob_gains(arm_model.Phi, arm_model.Gamma, np.eye(4), np.eye(4), K, K, TAU_MAX, WBAR, DBAR)
