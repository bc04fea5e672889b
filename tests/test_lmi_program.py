"""Affine LMIs by probing (systems.lmi_program): the coefficients recovered from one stacked evaluation
against a known affine function, and against one probe at a time on the design's own programs (to
floating-point rounding: the program the solver sees does not depend on how the probes are evaluated;
the designs' continuity is tested in tests/test_lmi_continuity.py), and the parabolic decay-rate rule."""
from __future__ import annotations

import math

import numpy as np
import pytest

import systems.lmi_assembly as assembly
import systems.lmi_problem as problem_data
from systems.arm import ArmParameters
from systems.lmi import default_disturbance_model
from systems.lmi_program import Layout, affine_lmis, block, parabola_vertex, refined_lam, transpose
from systems.nominal_model import nominal_model_from_arm


def _layout() -> Layout:
    layout = Layout()
    layout.add_sym("Q", 3)
    layout.add_diag("U", 2)
    layout.add_full("X", 2, 3)
    layout.add_scalar("g")
    return layout


def test_layout_packs_in_the_documented_order():
    layout = _layout()
    assert layout.size == 6 + 2 + 6 + 1
    v = layout.unpack(np.arange(1.0, 16.0))
    np.testing.assert_array_equal(v["Q"], [[1, 2, 3], [2, 4, 5], [3, 5, 6]])     # upper triangle, row by row
    np.testing.assert_array_equal(v["U"], np.diag([7.0, 8.0]))
    np.testing.assert_array_equal(v["X"], [[9, 10, 11], [12, 13, 14]])          # row-major
    assert v["g"] == 15.0 and layout.index("g") == 14 and layout.index("X") == 8


def test_affine_lmis_recovers_a_known_affine_function():
    """M(x) = [[Q + g I + C0, X'], [X, U - I]] and A Q A': F0 + sum x_i F_i equals M(x) written here
    with plain numpy at random points, and only the variables that enter are listed."""
    rng = np.random.default_rng(3)
    A = rng.normal(size=(2, 3))
    C0 = rng.normal(size=(3, 3))
    C0 = C0 + C0.T
    layout = _layout()

    def assemble(v):
        return [block([[v["Q"] + v["g"] * np.eye(3) + C0, transpose(v["X"])], [v["X"], v["U"] - np.eye(2)]]),
                A @ v["Q"] @ A.T]

    (F_big, used_big), (F_small, used_small) = affine_lmis(layout, assemble)
    np.testing.assert_array_equal(used_big, np.arange(layout.size))
    np.testing.assert_array_equal(used_small, np.arange(6))                  # only Q enters A Q A'
    for _ in range(5):
        x = rng.normal(size=layout.size)
        iu = np.triu_indices(3)
        Q = np.zeros((3, 3))
        Q[iu] = x[:6]
        Q = Q + np.triu(Q, 1).T
        U, X, g = np.diag(x[6:8]), x[8:14].reshape(2, 3), x[14]
        big = np.block([[Q + g * np.eye(3) + C0, X.T], [X, U - np.eye(2)]])
        small = A @ Q @ A.T
        for F, used, expected in ((F_big, used_big, big), (F_small, used_small, small)):
            value = F[0] + sum(xi * Fi for xi, Fi in zip(x[used], F[1:]))
            np.testing.assert_allclose(value, 0.5 * (expected + expected.T), rtol=1e-12, atol=1e-12)


def _one_probe_at_a_time(layout: Layout, assemble) -> list:
    """Reference: assemble called once per probe on 2-D matrices, F_i = sym(M(e_i) - M(0))."""
    zero = np.zeros(layout.size)
    base = assemble(layout.unpack(zero))
    probes = [[M - M0 for M, M0 in zip(assemble(layout.unpack(e)), base)] for e in np.eye(layout.size)]
    out = []
    for j, M0 in enumerate(base):
        used = [i for i in range(layout.size) if np.any(probes[i][j] != 0.0)]
        out.append(([0.5 * (M0 + M0.T)] + [0.5 * (probes[i][j] + probes[i][j].T) for i in used], used))
    return out


# Coefficients are sums of a few products of the (scaled) data with 0/1 probes; a stacked matmul may
# order them differently from a 2-D one. Allowed difference: 1e-13 of the largest coefficient of the
# matrix (about 500 ulp); a wrong or missing probe changes a coefficient by O(1) of its size.
COEFF_RTOL = 1e-13


def _dense(F: list, used, size: int) -> np.ndarray:
    """(1 + size, rows, cols): F0 and every probe's coefficient, zero for the probes not listed."""
    out = np.zeros((1 + size,) + np.shape(F[0]))
    out[0] = F[0]
    for i, Fi in zip(used, F[1:]):
        out[1 + i] = Fi
    return out


@pytest.mark.parametrize("options", [dict(), dict(K3="joint", initial_errors=[[0.01, -0.02, 0.0, 0.1]]),
                                     dict(ebar=1e-4)])
@pytest.mark.parametrize("select_gamma", [None, 1.001])
def test_stacked_probing_recovers_the_program(monkeypatch, options, select_gamma):
    model = nominal_model_from_arm(ArmParameters(), 0.01)
    Wf, Uf, K2, V2, K3 = default_disturbance_model(model.Gamma)
    K3 = options.pop("K3", K3)
    problem = problem_data._problem(model.Phi, model.Gamma, Wf, Uf, K2, V2, 5.0, 0.37, 0.12, None, K3, 0.5,
                           options.get("initial_errors"), options.get("ebar", 0.0))
    sc = problem_data._scaled(problem, problem_data._state_scale(problem.Gamma, "auto") * 3e-3, 1e-5)
    captured = []
    real = assembly.lmi_program
    monkeypatch.setattr(assembly, "lmi_program", lambda layout, assemble, **kw: captured.append((layout, assemble))
                        or real(layout, assemble, **kw))
    prog, _, _ = assembly._build_program(sc, 0.83, 1e-6, 1e-6, select_gamma)
    layout, assemble = captured[0]
    stacked = affine_lmis(layout, assemble)
    reference = _one_probe_at_a_time(layout, assemble)
    assert len(stacked) == len(reference)
    for (F, used), (F_ref, used_ref) in zip(stacked, reference):
        a, b = _dense(F, used, layout.size), _dense(F_ref, used_ref, layout.size)
        np.testing.assert_allclose(a, b, rtol=0, atol=COEFF_RTOL * np.abs(b).max())
    # and that is what Drake holds: every LMI of the program, in order, on the variables listed
    bindings = prog.linear_matrix_inequality_constraints()
    kept = [(F, used) for F, used in stacked if len(used)]
    assert len(bindings) == len(kept)
    for binding, (F, used) in zip(bindings, kept):
        held = binding.evaluator().F()
        assert len(held) == len(F)
        for a, b in zip(held, F):
            np.testing.assert_allclose(a, b, rtol=0, atol=COEFF_RTOL * max(np.abs(F[0]).max(), 1.0))


def test_parabola_vertex_and_the_lam_rule():
    """The vertex of a parabola through three points (closed form here: f = (x - 0.37)^2 + 2 has its
    vertex at 0.37 for any three abscissae); the rule on a smooth quasi-convex curve lands on its
    minimiser to the stencil's quadratic accuracy and is a continuous function of the data."""
    def f(x):
        return (x - 0.37) ** 2 + 2.0

    for pts in ((0.1, 0.2, 0.9), (0.3, 0.35, 0.5)):
        assert parabola_vertex(pts, [f(x) for x in pts]) == pytest.approx(0.37, abs=1e-12)
    assert parabola_vertex((0.1, 0.2, 0.3), [1.0, 0.0, math.inf]) is None
    assert parabola_vertex((0.1, 0.2, 0.3), [0.0, 1.0, 0.0]) is None        # concave: no minimum

    def g(x, shift=0.0):        # not quadratic; minimiser 0.71 + shift
        return math.exp(3 * (x - 0.71 - shift)) - 3 * (x - 0.71 - shift)

    grid = (0.2, 0.4, 0.6, 0.8, 0.9, 0.95)
    lam = refined_lam(g, grid, 0.02)
    # stencil of half-width h = 0.02: vertex error ~ h^2 |g3| / (6 g2) ~ 2e-4 at most; measured below 1e-4
    assert lam == pytest.approx(0.71, abs=2e-4)
    # continuity: a 1e-6 shift of the curve moves the rule's output by ~1e-6, not by a grid step
    assert abs(refined_lam(lambda x: g(x, 1e-6), grid, 0.02) - lam) <= 2e-6
    # infeasible points (inf) are skipped
    assert refined_lam(lambda x: g(x) if x < 0.85 else math.inf, grid, 0.02) == pytest.approx(0.71, abs=2e-4)
