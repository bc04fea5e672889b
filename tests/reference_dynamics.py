"""Independent closed-form dynamics of the planar arm, from the textbook (Spong, Hutchinson &
Vidyasagar, "Robot Modeling and Control", sec. 7.4.2 / 6.4, two-link planar elbow arm).

Plain numpy; it does NOT use systems/arm.py, so the Drake model can be checked against it.
Parameters are passed as any object with the attributes ``masses``, ``lengths``, ``com_distances``,
``inertias`` (about z at the COM) and ``gravity`` (world 3-vector) - e.g. an ``ArmParameters``.

Equation of motion (Spong sign convention):  M(q) qddot + C(q, qdot) qdot + G(q) = tau,
with G(q) = dV/dq. Drake's ``CalcGravityGeneralizedForces`` returns tau_g = -G(q) and
``CalcBiasTerm`` returns C(q, qdot) qdot.

Relative joint angles: link i points along theta_i = q_1 + ... + q_i.
"""
from __future__ import annotations

import math

import numpy as np


def _unpack2(params):
    m1, m2 = (float(v) for v in params.masses)
    l1, _l2 = (float(v) for v in params.lengths)
    lc1, lc2 = (float(v) for v in params.com_distances)
    I1, I2 = (float(v) for v in params.inertias)
    return m1, m2, l1, lc1, lc2, I1, I2


def mass_matrix_2link(q, params) -> np.ndarray:
    """Spong's D(q), shape (2, 2)."""
    m1, m2, l1, lc1, lc2, I1, I2 = _unpack2(params)
    c2 = math.cos(q[1])
    d11 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2.0 * l1 * lc2 * c2) + I1 + I2
    d12 = m2 * (lc2**2 + l1 * lc2 * c2) + I2
    d22 = m2 * lc2**2 + I2
    return np.array([[d11, d12], [d12, d22]])


def coriolis_times_velocity_2link(q, qdot, params) -> np.ndarray:
    """C(q, qdot) qdot, shape (2,): with h = -m2 l1 lc2 sin q2,
    [h qdot2^2 + 2 h qdot1 qdot2, -h qdot1^2]."""
    _m1, m2, l1, _lc1, lc2, _I1, _I2 = _unpack2(params)
    h = -m2 * l1 * lc2 * math.sin(q[1])
    qd1, qd2 = float(qdot[0]), float(qdot[1])
    return np.array([h * qd2**2 + 2.0 * h * qd1 * qd2, -h * qd1**2])


def gravity_vector_2link(q, params) -> np.ndarray:
    """G(q) = dV/dq, shape (2,), for an arbitrary world gravity vector g = (gx, gy, gz).

    V = -sum_i m_i g . p_ci; only the in-plane components (gx, gy) matter. For g = (0, -g0, 0)
    this is Spong's [(m1 lc1 + m2 l1) g0 cos q1 + m2 lc2 g0 cos(q1+q2), m2 lc2 g0 cos(q1+q2)].
    """
    m1, m2, l1, lc1, lc2, _I1, _I2 = _unpack2(params)
    gx, gy = float(params.gravity[0]), float(params.gravity[1])
    s1, c1 = math.sin(q[0]), math.cos(q[0])
    s12, c12 = math.sin(q[0] + q[1]), math.cos(q[0] + q[1])
    # d p_c / d q1 and d q2 of the two centres of mass, p_c1 = lc1 (c1, s1), p_c2 = l1 (c1, s1) + lc2 (c12, s12)
    dpc1_dq1 = np.array([-lc1 * s1, lc1 * c1])
    dpc2_dq1 = np.array([-l1 * s1 - lc2 * s12, l1 * c1 + lc2 * c12])
    dpc2_dq2 = np.array([-lc2 * s12, lc2 * c12])
    g = np.array([gx, gy])
    return np.array([
        -(m1 * g @ dpc1_dq1 + m2 * g @ dpc2_dq1),
        -(m2 * g @ dpc2_dq2),
    ])


def tip_position_2link(q, lengths) -> np.ndarray:
    """Spong's forward kinematics [l1 c1 + l2 c12, l1 s1 + l2 s12]."""
    l1, l2 = float(lengths[0]), float(lengths[1])
    return np.array([
        l1 * math.cos(q[0]) + l2 * math.cos(q[0] + q[1]),
        l1 * math.sin(q[0]) + l2 * math.sin(q[0] + q[1]),
    ])


def tip_jacobian_2link(q, lengths) -> np.ndarray:
    """Spong's J(q) = [[-l1 s1 - l2 s12, -l2 s12], [l1 c1 + l2 c12, l2 c12]]."""
    l1, l2 = float(lengths[0]), float(lengths[1])
    s1, c1 = math.sin(q[0]), math.cos(q[0])
    s12, c12 = math.sin(q[0] + q[1]), math.cos(q[0] + q[1])
    return np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]])


def continuous_linearization_2link(q, params) -> tuple[np.ndarray, np.ndarray]:
    """Linearisation of x = [q; qdot], u = tau at (q, qdot = 0) with gravity removed:
    A = [[0, I], [0, 0]], B = [[0], [M(q)^-1]] (the C(q, qdot) qdot term is quadratic in qdot)."""
    M = mass_matrix_2link(q, params)
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [np.zeros((2, 2)), np.zeros((2, 2))]])
    B = np.vstack([np.zeros((2, 2)), np.linalg.inv(M)])
    return A, B


def gravity_gradient_2link(q, params) -> np.ndarray:
    """dG/dq (2, 2) of :func:`gravity_vector_2link` in closed form (any in-plane gravity (gx, gy)).

    With u(t) = (cos t, sin t), a1 = m1 lc1 + m2 l1: G = -[a1 g.u'(t1) + m2 lc2 g.u'(t12), m2 lc2 g.u'(t12)]
    and d/dt (g.u'(t)) = g.u''(t) = -(g.u(t)).
    """
    m1, m2, l1, lc1, lc2, _I1, _I2 = _unpack2(params)
    gx, gy = float(params.gravity[0]), float(params.gravity[1])
    t1, t12 = float(q[0]), float(q[0] + q[1])
    a1 = m1 * lc1 + m2 * l1

    def g_ddot(t):
        return -(gx * math.cos(t) + gy * math.sin(t))

    d2 = -m2 * lc2 * g_ddot(t12)
    return np.array([[-a1 * g_ddot(t1) + d2, d2], [d2, d2]])


def plant_linearization_2link(q, params) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, u0) of x = [q; qdot], u = tau at (q, 0) with gravity and u0 = G(q):
    A = [[0, I], [-M^-1 dG/dq, 0]], B = [[0], [M^-1]]."""
    Minv = np.linalg.inv(mass_matrix_2link(q, params))
    Z, I = np.zeros((2, 2)), np.eye(2)
    A = np.block([[Z, I], [-Minv @ gravity_gradient_2link(q, params), Z]])
    return A, np.vstack([Z, Minv]), gravity_vector_2link(q, params)


# ---- generic n-link planar chain (same textbook construction: D = sum m Jv^T Jv + Jw^T I Jw) ----


def _com_jacobians_nlink(q, params):
    n = len(params.masses)
    theta = np.cumsum(np.asarray(q, dtype=float))
    lengths = np.asarray(params.lengths, dtype=float)
    coms = np.asarray(params.com_distances, dtype=float)
    jacobians = []
    for i in range(n):
        # p_ci = sum_{j<i} l_j u(theta_j) + lc_i u(theta_i); d u(theta_j)/d q_k = u'(theta_j) for k <= j
        Jv = np.zeros((2, n))
        for j in range(i + 1):
            reach = lengths[j] if j < i else coms[i]
            du = reach * np.array([-math.sin(theta[j]), math.cos(theta[j])])
            Jv[:, : j + 1] += du[:, None]
        jacobians.append(Jv)
    return jacobians


def mass_matrix_nlink(q, params) -> np.ndarray:
    """D(q) = sum_i m_i Jv_i^T Jv_i + I_i Jw_i^T Jw_i, Jw_i = [1 ... 1 (i times), 0 ...]; shape (n, n)."""
    n = len(params.masses)
    D = np.zeros((n, n))
    for i, Jv in enumerate(_com_jacobians_nlink(q, params)):
        Jw = np.zeros((1, n))
        Jw[0, : i + 1] = 1.0
        D += float(params.masses[i]) * Jv.T @ Jv + float(params.inertias[i]) * Jw.T @ Jw
    return D


def gravity_vector_nlink(q, params) -> np.ndarray:
    """G(q) = -sum_i m_i Jv_i^T g_xy, shape (n,)."""
    g = np.array([float(params.gravity[0]), float(params.gravity[1])])
    n = len(params.masses)
    G = np.zeros(n)
    for i, Jv in enumerate(_com_jacobians_nlink(q, params)):
        G -= float(params.masses[i]) * Jv.T @ g
    return G
