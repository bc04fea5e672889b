"""Affine LMIs by probing (systems.lmi_program): the coefficients recovered from one stacked evaluation
against a known affine function, and against one probe at a time on the design's own programs (bit
for bit: the designs' certificates must not depend on how the probes are evaluated, docs/decisions.md)."""
from __future__ import annotations

import numpy as np
import pytest

import systems.lmi as lmi
from systems.arm import ArmParameters
from systems.lmi import default_disturbance_model
from systems.lmi_program import Layout, affine_lmis, block, transpose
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


@pytest.mark.parametrize("options", [dict(), dict(K3="joint", initial_errors=[[0.01, -0.02, 0.0, 0.1]]),
                                     dict(ebar=1e-4)])
@pytest.mark.parametrize("polish_gamma", [None, 0.05])
def test_stacked_probing_equals_one_probe_at_a_time_bit_for_bit(monkeypatch, options, polish_gamma):
    model = nominal_model_from_arm(ArmParameters(), 0.01)
    Wf, Uf, K2, V2, K3 = default_disturbance_model(model.Gamma)
    K3 = options.pop("K3", K3)
    problem = lmi._problem(model.Phi, model.Gamma, Wf, Uf, K2, V2, 5.0, 0.37, 0.12, None, K3, 0.5,
                           options.get("initial_errors"), options.get("ebar", 0.0))
    sc = lmi._scaled(problem, lmi._state_scale(problem.Gamma, "auto"))
    captured = []
    real = lmi.lmi_program
    monkeypatch.setattr(lmi, "lmi_program", lambda layout, assemble, **kw: captured.append((layout, assemble))
                        or real(layout, assemble, **kw))
    prog, _, _ = lmi._build_program(sc, 0.83, 1e-9, 1e-6, polish_gamma)
    layout, assemble = captured[0]
    stacked = affine_lmis(layout, assemble)
    reference = _one_probe_at_a_time(layout, assemble)
    assert len(stacked) == len(reference)
    for (F, used), (F_ref, used_ref) in zip(stacked, reference):
        assert list(used) == used_ref
        assert len(F) == len(F_ref) and all(np.array_equal(a, b) for a, b in zip(F, F_ref))
    # and that is what Drake holds: every LMI of the program, in order, the same floats
    bindings = prog.linear_matrix_inequality_constraints()
    kept = [F for F, used in stacked if len(used)]
    assert len(bindings) == len(kept)
    for binding, F in zip(bindings, kept):
        assert all(np.array_equal(a, b) for a, b in zip(binding.evaluator().F(), F))
