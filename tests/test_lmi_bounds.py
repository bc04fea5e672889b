"""Per-joint disturbance bounds in both certificate forms (systems/lmi_bounds.py), the certificate of given
gains and the reference's unmatched input: every design re-checked with numpy from its export alone
(tests/certificate_check.py: every LMI's eigenvalues, the budget, the region), never by a solver's status.

Tolerances: the bounds of two designs that solve the same program are compared at 1e-9 relative (the
selection is continuous in its data, tests/test_lmi_continuity.py; measured: 0), a design against the main
job's output at 1e-6 relative (the re-check's BOUND_RTOL).
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from certificate_check import recheck_exported
from diagrams.config import ScenarioConfig
from diagrams.run.calibration import design_for
from diagrams.wiring.full import nominal_model
from systems.lmi import default_disturbance_model, design_dob_gains
from systems.lmi_sector import design_dob_gains_sector

T = 0.01
CONFIG = ScenarioConfig()
MODEL = nominal_model(CONFIG)
WF, UF, K2, V2, K3 = default_disturbance_model(MODEL.Gamma, 0.5)
PER_JOINT = {"wbar": np.array([0.3, 0.2]), "dbar": np.array([0.07, 0.05])}
# the main job's calibrated bounds and its design's bound on main before per-joint bounds (metrics.json, lmi)
MAIN_JOB = {"wbar": 0.3707879221379857, "dbar": 0.1, "ebar": 4.624063202311794e-06, "bound": 0.0024837187510221045}


def vertex(**kwargs):
    return design_dob_gains(MODEL.Phi, MODEL.Gamma, WF, UF, K2, V2, tau_max=5.0, K3=K3, **kwargs)


def exported(design) -> dict:
    return json.loads(json.dumps(design.to_json_dict()))


@pytest.fixture(scope="module")
def per_joint_vertex():
    return vertex(**PER_JOINT)


@pytest.fixture(scope="module")
def scalar_vertex():
    return vertex(wbar=0.37, dbar=0.1)


def test_a_per_joint_vertex_design_rechecks_from_its_export(per_joint_vertex):
    data = exported(per_joint_vertex)
    assert data["bound_form"] == "per_joint" and len(data["mu_w"]) == 2 and len(data["mu_d"]) == 2
    assert recheck_exported(data) == []
    # the per-joint bounds b_i = sqrt(Cz_i Q1 Cz_i') beside the norm bound (recomputed with numpy)
    Q1 = np.linalg.inv(np.asarray(data["P1"]))
    b = np.sqrt(np.diag(np.asarray(data["Cz"]) @ Q1 @ np.asarray(data["Cz"]).T))
    assert data["bound_per_joint"] == pytest.approx(b.tolist(), rel=1e-9)
    assert max(b) <= data["bound"] <= np.linalg.norm(b) * (1 + 1e-9)


@pytest.mark.parametrize("key, index, factor, word", [
    ("mu_d", 0, 0.1, "vertex LMI"),        # one joint's multiplier too small: the LMI fails
    ("dbar", 1, 3.0, "budget"),            # one joint's bound larger than the design's: the budget fails
    ("wbar", 0, 40.0, "budget"),           # ... and with w: its budget term (and region) fail
])
def test_changing_one_joint_of_a_per_joint_certificate_fails_the_recheck(per_joint_vertex, key, index, factor, word):
    data = exported(per_joint_vertex)
    data[key][index] *= factor
    failures = recheck_exported(data)
    assert any(word in failure for failure in failures), failures


def test_a_per_joint_sector_design_rechecks_and_is_a_vertex_certificate():
    design = design_dob_gains_sector(MODEL.Phi, MODEL.Gamma, WF, UF, K2, V2, K3, 5.0, PER_JOINT["wbar"],
                                     PER_JOINT["dbar"])
    data = exported(design)
    assert data["certificate"] == "sector" and data["bound_form"] == "per_joint"
    assert recheck_exported(data) == []
    vertex_form = design.as_vertex_design()            # V1 = K1 - G: all 2^n vertex LMIs with diag(mu) hold
    assert recheck_exported(exported(vertex_form)) == []


def test_one_joint_per_joint_bounds_are_the_scalar_form():
    """With one component the box |w_1| <= wbar is the ball |w| <= wbar: the same design."""
    Phi = np.array([[1.0, T], [0.0, 1.0]])
    Gamma = np.array([[0.5 * T * T], [T]])
    Wf, Uf, K2_1, V2_1, K3_1 = default_disturbance_model(Gamma, 0.5)
    scalar = design_dob_gains(Phi, Gamma, Wf, Uf, K2_1, V2_1, tau_max=5.0, wbar=0.5, dbar=0.1, K3=K3_1)
    box = design_dob_gains(Phi, Gamma, Wf, Uf, K2_1, V2_1, tau_max=5.0, wbar=np.array([0.5]),
                           dbar=np.array([0.1]), K3=K3_1)
    assert box.bound == pytest.approx(scalar.bound, rel=1e-9)
    np.testing.assert_allclose(box.K1, scalar.K1, rtol=1e-9)
    assert recheck_exported(exported(box)) == [] and recheck_exported(exported(scalar)) == []


def test_the_scalar_form_reproduces_the_main_job_design():
    """The 2-norm design at the main job's calibrated bounds is the one before per-joint bounds, and
    the box with the same numbers on every joint (which contains that ball) certifies no smaller bound."""
    design = design_for(CONFIG, MODEL, MAIN_JOB["wbar"], MAIN_JOB["dbar"], MAIN_JOB["ebar"])
    assert design.bound_form == "scalar"
    assert design.bound == pytest.approx(MAIN_JOB["bound"], rel=1e-6)
    box = design_for(CONFIG, MODEL, np.full(2, MAIN_JOB["wbar"]), np.full(2, MAIN_JOB["dbar"]), MAIN_JOB["ebar"])
    assert box.bound >= design.bound * (1 - 1e-6)


@pytest.mark.parametrize("form", ["vertex", "sector"])
def test_the_certificate_of_given_gains_keeps_them_and_rechecks(form, scalar_vertex):
    """K1 of the scalar design, certified for per-joint bounds (the run's default certificate, docs/certificate.md)."""
    if form == "vertex":
        gains = scalar_vertex
        certificate = vertex(K1=gains.K1, **PER_JOINT)
    else:
        gains = design_dob_gains_sector(MODEL.Phi, MODEL.Gamma, WF, UF, K2, V2, K3, 5.0, 0.37, 0.1)
        certificate = design_dob_gains_sector(MODEL.Phi, MODEL.Gamma, WF, UF, K2, V2, K3, 5.0, PER_JOINT["wbar"],
                                              PER_JOINT["dbar"], K1=gains.K1)
    np.testing.assert_array_equal(certificate.K1, gains.K1)
    assert recheck_exported(exported(certificate)) == []
    # these per-joint bounds lie inside the ball of the gains' design: the gains admit a smaller bound for them
    assert certificate.bound < gains.bound


def test_the_reference_unmatched_input_enters_the_vertex_certificate(scalar_vertex):
    """rbar: r = Pi rho in the complement of range(Gamma) enters xi only; the re-check builds that column
    from SciPy's null space of Gamma', and a design for a smaller rbar does not certify the larger."""
    design = vertex(wbar=0.37, dbar=0.1, rbar=6e-4)
    data = exported(design)
    assert data["rbar"] == 6e-4 and data["mu_r"] > 0
    assert recheck_exported(data) == []
    assert design.bound > scalar_vertex.bound
    data["rbar"] *= 3.0
    assert any("budget" in failure for failure in recheck_exported(data))
