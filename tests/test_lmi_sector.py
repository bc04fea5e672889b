"""Sector-form LMI (systems.lmi_sector) against the vertex form (systems.lmi) where both apply (n = 2),
and the numpy re-check of its exported certificate by the test-side oracle (tests/certificate_check.py:
the inequality rebuilt there with numpy, never the production ``sector_lmi_matrix``, never the
solver's status)."""
from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from certificate_check import from_json, recheck_exported, sector_check

from systems.arm import ArmParameters
from systems.lmi import CertificateError, default_disturbance_model, design_dob_gains
from systems.lmi_sector import design_dob_gains_sector
from systems.nominal_model import nominal_model_from_arm


@pytest.fixture(scope="module")
def two_link_case():
    model = nominal_model_from_arm(ArmParameters(), 0.01)
    Wf, Uf, K2, V2, K3 = default_disturbance_model(model.Gamma, 0.5)
    return model, (Wf, Uf, K2, V2, K3)


@pytest.fixture(scope="module")
def sector(two_link_case):
    model, (Wf, Uf, K2, V2, K3) = two_link_case
    return design_dob_gains_sector(model.Phi, model.Gamma, Wf, Uf, K2, V2, K3, 5.0, 1.0, 0.58, lams=(0.75,),
                                   region_margin=1e-5)


def test_sector_and_vertex_forms_agree_at_n2(two_link_case, sector):
    model, (Wf, Uf, K2, V2, K3) = two_link_case
    vertex = design_dob_gains(model.Phi, model.Gamma, Wf, Uf, K2, V2, tau_max=5.0, wbar=1.0, dbar=0.58, K3=K3,
                              lam=0.75)
    # same optimum of the position-error bound at the same decay rate (K2 = V2)
    assert sector.bound == pytest.approx(vertex.bound, rel=1e-3)
    # the sector certificate with V1 = K1 - G is a vertex certificate: all 2^n vertex LMIs hold
    certificate = sector.as_vertex_design().verify()
    assert certificate.n_vertices == 4 and min(certificate.vertex_lmi_min_eigenvalues) > 0


def test_sector_certificate_rechecks_with_numpy(sector):
    exported = json.loads(json.dumps(sector.to_json_dict()))
    assert exported["certificate"] == "sector"
    assert recheck_exported(exported) == []
    c = sector_check(sector)
    # strict LMI: the design imposes every block >= eps I (eps = 1e-5 in scaled units), so the
    # Jacobi-scaled minimum eigenvalue is positive with no allowance
    assert c["lmi_min"] > 0 and c["closed_rho"] < 1 and c["min_S"] > 0
    Q1 = np.linalg.inv(sector.P1)
    # the bound from the exported matrices: sqrt(lambda_max) of the position block of P1^-1; 1e-6
    # relative (the design reports it x (1 + 1e-9), P1^-1 vs its Q1 differs by roundings)
    assert np.sqrt(np.linalg.eigvalsh(Q1[:2, :2])[-1]) == pytest.approx(sector.bound, rel=1e-6)
    np.testing.assert_allclose(np.array(exported["V1"]), np.array(exported["K1"]) - np.array(exported["G"]),
                               rtol=0, atol=1e-9 * np.abs(exported["K1"]).max())


def _mutated(exported: dict, key: str, change) -> dict:
    out = copy.deepcopy(exported)
    out[key] = change(np.asarray(out[key], dtype=float)).tolist() if isinstance(out[key], list) else change(out[key])
    return out


@pytest.mark.parametrize("key, change, word", [
    ("tau_max", lambda v: 0.5 * v, "region"),
    ("bound", lambda v: v / 10.0, "bound"),
    ("K1", lambda v: 1.5 * v, "sector LMI"),
    ("G", lambda v: v + 0.05 * np.abs(v).max(), "V1 != K1 - G"),
    ("V1", lambda v: v * (1 + 1e-6), "V1 != K1 - G"),
    ("Ssec", lambda v: -v, "multiplier S"),
    ("P1", lambda v: 0.5 * v, "sector LMI|region"),
    ("P2", lambda v: -v, "P2 not positive"),
    ("lam", lambda v: 1.0, "lam"),
    ("mu_d", lambda v: 0.0, "mu_w"),
    ("wbar", lambda v: 10.0 * v, "budget|region"),
    ("Phi", lambda v: v * 1.01, "sector LMI"),
])
def test_any_single_mutated_sector_field_fails_the_recheck(sector, key, change, word):
    exported = json.loads(json.dumps(sector.to_json_dict()))
    failures = recheck_exported(_mutated(exported, key, change))
    assert failures and any(__import__("re").search(word, f) for f in failures), failures


def test_a_violated_sector_certificate_is_refused(sector):
    import dataclasses

    worse = dataclasses.replace(sector, K1=sector.K1 * 1.5)        # gains that the certificate does not cover
    with pytest.raises(CertificateError, match="W - M. Pbar M not positive definite"):
        worse.verify()
    tight = dataclasses.replace(sector, tau_max=sector.tau_max * 0.5)
    with pytest.raises(CertificateError, match="region of joint"):
        tight.verify()


# the reference's unmatched part r = (I - Gamma pinv(Gamma)) Lambda (docs/certificate.md): 6e-4 rad per
# sample bounds the two-link arm's default run (measured max 4.8e-4)
RBAR = 6e-4


@pytest.fixture(scope="module")
def sector_with_r(two_link_case):
    model, (Wf, Uf, K2, V2, K3) = two_link_case
    return design_dob_gains_sector(model.Phi, model.Gamma, Wf, Uf, K2, V2, K3, 5.0, 1.0, 0.58, lams=(0.75,),
                                   region_margin=1e-5, rbar=RBAR)


def test_the_reference_unmatched_input_enters_the_sector_certificate(two_link_case, sector, sector_with_r):
    """rbar > 0: r = Pi rho enters xi only, with mu_r I in W and rbar^2 mu_r in the budget; the oracle
    rebuilds the r column from SciPy's null space of Gamma' (never the production builder)."""
    model, (Wf, Uf, K2, V2, K3) = two_link_case
    exported = json.loads(json.dumps(sector_with_r.to_json_dict()))
    assert exported["rbar"] == RBAR and exported["mu_r"] > 0 and exported["ebar"] == 0.0
    assert recheck_exported(exported) == []
    c = sector_check(from_json(exported))
    # strict LMI (>= eps I in scaled units): the negated inequality's eigenvalues are all negative
    assert c["negated_lmi_max"] < 0 and c["lmi_min"] > 0
    budget = (1.0 - exported["lam"] - exported["wbar"] ** 2 * exported["mu_w"] - exported["dbar"] ** 2 * exported["mu_d"]
              - RBAR ** 2 * exported["mu_r"])
    assert budget >= 0.0 and c["budget"] == pytest.approx(budget, abs=1e-15)
    # r costs: the budget rbar^2 mu_r is taken from w and delta, the bound grows
    assert RBAR ** 2 * exported["mu_r"] > 1e-3 and sector_with_r.bound > sector.bound
    # the vertex form with the same r input (its own program) finds the same optimum at n = 2 ...
    vertex = design_dob_gains(model.Phi, model.Gamma, Wf, Uf, K2, V2, tau_max=5.0, wbar=1.0, dbar=0.58, K3=K3,
                              lam=0.75, rbar=RBAR)
    assert sector_with_r.bound == pytest.approx(vertex.bound, rel=1e-3)
    # ... and the sector certificate with V1 = K1 - G is a vertex certificate with the r column at every vertex
    assert min(sector_with_r.as_vertex_design().verify().vertex_lmi_min_eigenvalues) > 0


def test_an_understated_rbar_fails_the_sector_recheck(sector, sector_with_r):
    """Mutations: the design for RBAR does not certify 3 x RBAR (budget), and the design without r does
    not certify RBAR with any multiplier mu_r: the budget leaves no room for mu_r >= |Pi' P1 Pi|, and a
    mu_r the budget admits violates the LMI."""
    exported = json.loads(json.dumps(sector_with_r.to_json_dict()))
    assert any("budget" in f for f in recheck_exported(_mutated(exported, "rbar", lambda v: 3.0 * v)))
    import dataclasses

    with pytest.raises(CertificateError, match="budget"):
        dataclasses.replace(sector_with_r, rbar=3.0 * RBAR).verify()
    without = json.loads(json.dumps(sector.to_json_dict()))
    assert without["rbar"] == 0.0 and recheck_exported(without) == []
    claimed = dict(without, rbar=RBAR, mu_r=exported["mu_r"])         # the multiplier the r design needed
    assert any("budget" in f for f in recheck_exported(claimed))
    room = sector_check(from_json(without))["budget"]
    affordable = dict(without, rbar=RBAR, mu_r=0.5 * room / RBAR ** 2)   # within the budget: the LMI fails
    failures = recheck_exported(affordable)
    assert failures and all("budget" not in f for f in failures) and any("sector LMI" in f for f in failures)
    assert sector_check(from_json(affordable))["negated_lmi_max"] > 0


def test_the_plant_unmatched_input_enters_the_sector_certificate(two_link_case, sector_with_r):
    """ebar > 0: e enters xi and, through the observer, w~ (-K3 e); the oracle rebuilds both entries."""
    model, (Wf, Uf, K2, V2, K3) = two_link_case
    design = design_dob_gains_sector(model.Phi, model.Gamma, Wf, Uf, K2, V2, K3, 5.0, 1.0, 0.58, lams=(0.75,),
                                     region_margin=1e-5, rbar=RBAR, ebar=1e-4)
    exported = json.loads(json.dumps(design.to_json_dict()))
    assert exported["ebar"] == 1e-4 and exported["mu_e"] > 0 and recheck_exported(exported) == []
    assert design.bound > sector_with_r.bound
    assert any("budget" in f for f in recheck_exported(_mutated(exported, "ebar", lambda v: 3.0 * v)))
    # a multiplier the budget admits at 10 x ebar (mu_e / 100) violates the LMI
    failures = recheck_exported(dict(exported, ebar=1e-3, mu_e=exported["mu_e"] / 100.0))
    assert failures and any("sector LMI" in f for f in failures)


def test_unmatched_input_bounds_are_validated(two_link_case):
    model, (Wf, Uf, K2, V2, K3) = two_link_case
    with pytest.raises(ValueError, match="rbar"):
        design_dob_gains_sector(model.Phi, model.Gamma, Wf, Uf, K2, V2, K3, 5.0, 1.0, 0.58, rbar=-1e-4)
    with pytest.raises(ValueError, match="ebar"):
        design_dob_gains_sector(model.Phi, model.Gamma, Wf, Uf, K2, V2, K3, 5.0, 1.0, 0.58, ebar=[1e-4, 1e-4])


def test_a_sector_design_file_with_rbar_loads_back_rechecked(two_link_case, sector_with_r):
    """systems.design_file: the exported sector design keeps rbar and mu_r (and loads per-joint bounds,
    lists); a file that claims 3 x rbar fails its re-check with numpy before use."""
    from systems.design_file import DesignFileError, load_design

    model, (Wf, Uf, K2, V2, K3) = two_link_case
    per_joint = design_dob_gains_sector(model.Phi, model.Gamma, Wf, Uf, K2, V2, K3, 5.0, np.array([0.3, 0.2]),
                                        np.array([0.08, 0.05]), lams=(0.75,), rbar=RBAR)
    for design in (sector_with_r, per_joint):
        data = json.loads(json.dumps(design.to_json_dict()))
        assert recheck_exported(data) == []
        loaded = load_design(data, model.Phi, model.Gamma)
        assert (loaded.rbar, loaded.mu_r) == (design.rbar, design.mu_r) and loaded.bound_form == design.bound_form
        np.testing.assert_array_equal(loaded.K1, design.K1)
        with pytest.raises(DesignFileError, match="certificate: the re-check with numpy failed.*budget"):
            load_design(dict(data, rbar=3.0 * RBAR), model.Phi, model.Gamma)
