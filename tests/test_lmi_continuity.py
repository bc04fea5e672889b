"""The LMI designs select a unique optimum that moves continuously with their inputs (docs/theory.md §7,
"selection rule"): small relative steps of wbar, dbar, ebar and the model move every gain and the
bound by at most the amounts below, for the vertex form (the two-link arm, n = 2) and the sector
form (a three-link arm built here, n = 3).

Allowed changes (relative, Frobenius norm for matrices) and where they come from. Every solve of both
designs runs Clarabel at ``systems.lmi_solve.CLARABEL_TOL`` = 1e-8 (gap and feasibility; Clarabel's
defaults, passed explicitly) in the programs' scaled coordinates:

* step 1e-10: gains <= 1e-3, bound <= 1e-6. The exact optimum moves by ~1e-10; what is left is the
  solver's accuracy on the selected point. A point met to 1e-8 in gap and feasibility is fixed only to
  about the square root of that along the selection's weakly curved directions: measured 2.5e-5 to
  9.4e-5 on the gains (vertex), 8.2e-4 (vertex with ebar), 2.3e-4 (sector); the bound, a value,
  reproduces to 1.1e-7 (vertex) and 9e-11 (sector).
* step 1e-4: gains <= 1e-2, bound <= 1e-3 (the bound's sensitivity to the data is of order 1:
  measured 1.0e-4 for the 1e-4 step of dbar, 2.2e-4 for Gamma; gains: ~1e-4 sensitivity plus the
  solver's 1e-4, measured up to 1.1e-3).

The previous design (flat optimum, Brent line search, max-strictness polish, scaling from a
non-unique solve) moved K1 by 2.5 % for the 1e-10 step of wbar.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from systems.arm import ArmParameters
from systems.lmi import default_disturbance_model, design_dob_gains
from systems.lmi_sector import design_dob_gains_sector
from systems.nominal_model import nominal_model_from_arm

GAIN_TOL = {1e-10: 1e-3, 1e-4: 1e-2}
BOUND_TOL = {1e-10: 1e-6, 1e-4: 1e-3}


def relative(a, b) -> float:
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(np.asarray(b)))


def assert_close(design, base, step: float) -> None:
    for name in ("K1", "V1", "P1", "P2"):
        assert relative(getattr(design, name), getattr(base, name)) <= GAIN_TOL[step], name
    assert abs(design.bound - base.bound) <= BOUND_TOL[step] * base.bound


@pytest.fixture(scope="module")
def vertex_case():
    model = nominal_model_from_arm(ArmParameters(), 0.01)
    Wf, Uf, K2, V2, _ = default_disturbance_model(model.Gamma)
    inputs = dict(Phi=model.Phi, Gamma=model.Gamma, Wf=Wf, Uf=Uf, K2=K2, V2=V2, tau_max=5.0, wbar=0.385, dbar=0.125)
    return inputs, design_dob_gains(**inputs)


@pytest.mark.parametrize("name, step", [("wbar", 1e-10), ("wbar", 1e-4), ("dbar", 1e-10), ("dbar", 1e-4),
                                        ("Phi", 1e-10), ("Gamma", 1e-4)])
def test_vertex_design_moves_continuously(vertex_case, name, step):
    inputs, base = vertex_case
    design = design_dob_gains(**{**inputs, name: inputs[name] * (1.0 + step)})
    assert_close(design, base, step)


def test_vertex_design_continuous_in_ebar(vertex_case):
    inputs, _ = vertex_case
    base = design_dob_gains(**inputs, ebar=1e-4)
    for step in (1e-10, 1e-4):
        assert_close(design_dob_gains(**inputs, ebar=1e-4 * (1.0 + step)), base, step)


@pytest.fixture(scope="module")
def sector_case():
    params = ArmParameters(masses=(1.0, 1.0, 1.0), lengths=(0.2, 0.2, 0.2), com_distances=(0.1, 0.1, 0.1),
                           inertias=(0.003, 0.003, 0.003), q0=(math.pi / 3, math.pi / 3, math.pi / 3))
    model = nominal_model_from_arm(params, 0.01)
    Wf, Uf, K2, V2, K3 = default_disturbance_model(model.Gamma, 0.5)
    inputs = dict(Phi=model.Phi, Gamma=model.Gamma, Wf=Wf, Uf=Uf, K2=K2, V2=V2, K3=K3, tau_max=5.0, wbar=0.2,
                  dbar=0.125)
    return inputs, design_dob_gains_sector(**inputs)


@pytest.mark.parametrize("name, step", [("wbar", 1e-10), ("wbar", 1e-4), ("dbar", 1e-4), ("Phi", 1e-10)])
def test_sector_design_moves_continuously(sector_case, name, step):
    inputs, base = sector_case
    design = design_dob_gains_sector(**{**inputs, name: inputs[name] * (1.0 + step)})
    assert_close(design, base, step)
    # G enters only as V1 = K1 - G (|G| ~ 1e-3 |K1|): its change is measured against |K1|
    assert np.linalg.norm(design.G - base.G) <= GAIN_TOL[step] * np.linalg.norm(base.K1)
    # the sector multiplier S: the optimum drives U = S^-1 to its lower bound (systems.lmi_sector.U_MIN)
    assert relative(design.Ssec, base.Ssec) <= GAIN_TOL[step]
