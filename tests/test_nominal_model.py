"""Nominal model (eqs. 41-45): Drake linearisation of the gravity-free arm + ZOH, and the paper preset."""
from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
import scipy.linalg

import reference_dynamics as ref
from systems.arm import ArmParameters
from systems.nominal_model import (
    NominalModel,
    continuous_linearization,
    nominal_model_from_arm,
    paper_preset,
    zero_order_hold,
)

T = 0.01


@pytest.fixture(scope="module")
def params():
    return ArmParameters()


@pytest.fixture(scope="module")
def model(params):
    return nominal_model_from_arm(params, T)


def analytic_linearization(q, params):
    """Closed form at v = 0 with gravity removed: A = [[0, I], [0, 0]], B = [[0], [M(q)^-1]]."""
    n = len(q)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [np.zeros((n, n)), np.zeros((n, n))]])
    B = np.vstack([np.zeros((n, n)), np.linalg.inv(ref.mass_matrix_2link(q, params))])
    return A, B


def test_linearization_equals_analytic_at_q0(params):
    A, B = continuous_linearization(params, params.q0)
    A_ref, B_ref = analytic_linearization(params.q0, params)
    np.testing.assert_allclose(A, A_ref, atol=1e-10)
    np.testing.assert_allclose(B, B_ref, rtol=1e-10, atol=1e-10)


def test_linearization_removes_gravity_at_any_configuration(params):
    # with gravity the point would not be an equilibrium and A would contain -M^-1 dG/dq
    q = np.array([0.3, -1.1])
    A, B = continuous_linearization(params, q)
    A_ref, B_ref = analytic_linearization(q, params)
    np.testing.assert_allclose(A, A_ref, atol=1e-10)
    np.testing.assert_allclose(B, B_ref, rtol=1e-10, atol=1e-10)


def test_zoh_equals_scipy_expm_of_the_linearization(params, model):
    A, B = continuous_linearization(params, params.q0)
    E = scipy.linalg.expm(np.block([[A, B], [np.zeros((2, 6))]]) * T)      # eq. (43)
    np.testing.assert_allclose(model.Phi, E[:4, :4], atol=1e-10)
    np.testing.assert_allclose(model.Gamma, E[:4, 4:], atol=1e-10)
    # and the double-integrator closed form: Phi = [[I, T I], [0, I]], Gamma = [[T^2/2 Minv], [T Minv]]
    Minv = np.linalg.inv(ref.mass_matrix_2link(params.q0, params))
    np.testing.assert_allclose(model.Phi, np.block([[np.eye(2), T * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]]), atol=1e-12)
    np.testing.assert_allclose(model.Gamma, np.vstack([0.5 * T**2 * Minv, T * Minv]), rtol=1e-10, atol=1e-14)
    assert model.T == T and model.q_design == params.q0 and model.params is params


def test_q_design_and_zero_order_hold_helper(params):
    q = (0.5, 1.0)
    model = nominal_model_from_arm(params, T, q_design=q)
    Minv = np.linalg.inv(ref.mass_matrix_2link(q, params))
    np.testing.assert_allclose(model.Gamma[2:], T * Minv, rtol=1e-10)
    Phi, Gamma = zero_order_hold(np.zeros((1, 1)), np.ones((1, 1)), 2.0)
    assert Phi[0, 0] == pytest.approx(1.0) and Gamma[0, 0] == pytest.approx(2.0)


def test_gravity_torque_is_the_torque_that_balances_gravity(params, model):
    for q in (np.array(params.q0), np.array([0.2, -0.7]), np.zeros(2)):
        np.testing.assert_allclose(model.gravity_torque(q), ref.gravity_vector_2link(q, params), atol=1e-12)
    horizontal = nominal_model_from_arm(params.horizontal(), T)
    np.testing.assert_allclose(horizontal.gravity_torque(np.array(params.q0)), np.zeros(2), atol=1e-12)
    # the linearisation does not depend on gravity (it is removed there)
    np.testing.assert_allclose(horizontal.Phi, model.Phi, atol=1e-14)
    np.testing.assert_allclose(horizontal.Gamma, model.Gamma, atol=1e-14)


def test_nominal_model_is_frozen_and_read_only(model):
    with pytest.raises(Exception):
        model.T = 0.02
    with pytest.raises(ValueError):
        model.Phi[0, 0] = 3.0
    clone = pickle.loads(pickle.dumps(model))
    np.testing.assert_array_equal(clone.Phi, model.Phi)


def test_paper_preset_as_printed():
    preset = paper_preset()
    np.testing.assert_array_equal(preset.Phi, 0.1 * np.eye(4))
    np.testing.assert_array_equal(preset.Gamma, [[1, 0], [0, 1], [1, 0], [0, 1]])
    np.testing.assert_array_equal(preset.G_hat, [0.001, 0.001])
    np.testing.assert_array_equal(preset.Uf, np.eye(4))
    np.testing.assert_array_equal(preset.K1, [[-50, -6, -5.5, -0.5], [-5, -20, -2, -1]])
    np.testing.assert_allclose(preset.K2, 0.1 * np.array([[0.15, 0.25, 0.15, 0.25], [0.35, 0.5, 0.35, 0.5]]))
    np.testing.assert_array_equal(preset.V2, [[0.5, 0, 0.5, 0], [0.5, 0.5, 0.5, 0]])
    assert preset.K3.shape == (4, 4) and preset.V1.shape == (2, 4) and preset.Wf.shape == (4, 4)
    np.testing.assert_array_equal(preset.K3[:, :2], [[0.1, 0.2], [-0.1, 0.2], [0.1, -0.1], [-0.001, 0.1]])
    np.testing.assert_array_equal(preset.V1[:, 2:], [[-0.4981, -0.0082], [0.0037, -0.4898]])
    model = preset.model
    np.testing.assert_array_equal(model.gravity_torque(np.array([1.0, 2.0])), [0.001, 0.001])


def test_erratum_E10_paper_model_is_not_the_zoh_of_the_arm(model):
    """Phi_hat = 0.1 I4, Gamma_hat = [I; I] describe no arm: the ZOH of any rigid arm has Phi
    eigenvalues 1 (double integrator) and a Gamma of size ~T M^-1."""
    preset = paper_preset()
    difference = np.linalg.norm(preset.Phi - model.Phi)
    print(f"E10: |Phi_paper - Phi_zoh|_F = {difference:.3f}; eig Phi_zoh = {np.linalg.eigvals(model.Phi).real}, "
          f"|Gamma_paper - Gamma_zoh|_F = {np.linalg.norm(preset.Gamma - model.Gamma):.3f}")
    assert difference > 1.0
    np.testing.assert_allclose(np.abs(np.linalg.eigvals(model.Phi)), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.linalg.eigvals(preset.Phi)), 0.1)
    assert np.linalg.norm(preset.Gamma - model.Gamma) > 1.0


@pytest.mark.parametrize(
    "kwargs, word",
    [
        (dict(Phi=np.eye(3), Gamma=np.zeros((4, 2)), T=T, q_design=(0.0, 0.0)), "Phi"),
        (dict(Phi=np.eye(4), Gamma=np.zeros((3, 2)), T=T, q_design=(0.0, 0.0)), "Gamma"),
        (dict(Phi=np.eye(4), Gamma=np.zeros((4, 2)), T=-0.01, q_design=(0.0, 0.0)), "T"),
        (dict(Phi=np.eye(4), Gamma=np.zeros((4, 2)), T=T, q_design=(0.0,)), "q_design"),
        (dict(Phi=np.full((4, 4), np.nan), Gamma=np.zeros((4, 2)), T=T, q_design=(0.0, 0.0)), "Phi"),
        (dict(Phi=np.eye(4), Gamma=np.zeros((4, 2)), T=T, q_design=(0.0, 0.0), gravity_constant=(1.0,)), "gravity_constant"),
    ],
)
def test_nominal_model_rejects_bad_input(kwargs, word):
    with pytest.raises(ValueError, match=word):
        NominalModel(**kwargs)


def test_nominal_model_from_arm_rejects_bad_input(params):
    with pytest.raises(ValueError, match="T"):
        nominal_model_from_arm(params, 0.0)
    with pytest.raises(ValueError, match="q_design"):
        nominal_model_from_arm(params, T, q_design=(0.1, 0.2, 0.3))
    with pytest.raises(TypeError, match="params"):
        nominal_model_from_arm({"masses": (1, 1)}, T)
    with pytest.raises(ValueError, match="q"):
        nominal_model_from_arm(params, T).gravity_torque(np.zeros(3))


def test_three_link_arm_model():
    params3 = ArmParameters(masses=(1.0, 1.0, 1.0), lengths=(0.2, 0.2, 0.2), com_distances=(0.1, 0.1, 0.1),
                            inertias=(0.003, 0.003, 0.003), q0=(math.pi / 3, math.pi / 3, math.pi / 3))
    model3 = nominal_model_from_arm(params3, T)
    assert model3.Phi.shape == (6, 6) and model3.Gamma.shape == (6, 3)
    np.testing.assert_allclose(model3.Phi[:3, 3:], T * np.eye(3), atol=1e-12)
