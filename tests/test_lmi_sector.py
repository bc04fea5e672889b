"""Sector-form LMI (systems.lmi_sector) against the vertex form (systems.lmi) where both apply (n = 2),
and the numpy re-check of its exported certificate by the test-side oracle (tests/certificate_check.py:
the inequality rebuilt there with numpy, never the production ``sector_lmi_matrix``, never the
solver's status)."""
from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from certificate_check import recheck_exported, sector_check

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
