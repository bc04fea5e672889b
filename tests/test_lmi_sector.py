"""Sector-form LMI (systems.lmi_sector) against the vertex form (systems.lmi) where both apply (n = 2),
and the numpy re-check of its certificate: eigenvalues recomputed here, never the solver's status."""
from __future__ import annotations

import numpy as np
import pytest

from systems.arm import ArmParameters
from systems.lmi import CertificateError, default_disturbance_model, design_dob_gains
from systems.lmi_sector import design_dob_gains_sector, sector_lmi_matrix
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
    L = sector_lmi_matrix(sector.Phi, sector.Gamma, sector.Wf, sector.Uf, sector.K1, sector.K2, sector.K3,
                          sector.G, sector.Ssec, sector.P1, sector.P2, sector.lam, sector.mu_w, sector.mu_d)
    assert np.linalg.eigvalsh(L)[0] > -1e-12 * np.abs(L).max()
    assert np.max(np.abs(np.linalg.eigvals(sector.Phi + sector.Gamma @ sector.K1))) < 1
    Q1 = np.linalg.inv(sector.P1)
    assert np.sqrt(np.linalg.eigvalsh(Q1[:2, :2])[-1]) == pytest.approx(sector.bound, rel=1e-6)
    exported = sector.to_json_dict()
    assert exported["certificate"] == "sector"
    for key in ("G", "Ssec", "P1", "P2", "V1", "K1", "lam", "mu_w", "mu_d"):
        assert key in exported
    np.testing.assert_allclose(np.array(exported["V1"]), np.array(exported["K1"]) - np.array(exported["G"]))


def test_a_violated_sector_certificate_is_refused(sector):
    import dataclasses

    worse = dataclasses.replace(sector, K1=sector.K1 * 1.5)        # gains that the certificate does not cover
    with pytest.raises(CertificateError, match="W - M. Pbar M not positive definite"):
        worse.verify()
    tight = dataclasses.replace(sector, tau_max=sector.tau_max * 0.5)
    with pytest.raises(CertificateError, match="region of joint"):
        tight.verify()
