"""The peak statement (systems/lmi_peak.py, diagrams/results/peak_check.py, docs/certificate.md): its
linear programs against an independent formulation and closed forms, the bound against simulations of
the linear loop (the worst case of the LP attained, inputs of the class never beyond it), the export
re-checked with numpy/SciPy alone (tests/peak_oracle.py), and its hypotheses on synthetic runs: a run
outside the class is reported not certified, with the joint and the window that left it.

Tolerances: LP values at 1e-7 relative (HiGHS at 1e-10 on programs scaled to O(1), both formulations);
simulated errors against the bound with no allowance beyond 1e-12 relative (float round-off of a
400-step recursion).
"""
from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
from scipy import sparse
from scipy.optimize import linprog

from peak_oracle import channel_lp, recheck_peak
from test_certificate_hypotheses import MODEL, N_SAMPLES, make_design, synthetic_run
from diagrams.results.certificate import check_run
from diagrams.results.peak_check import check_peak, class_measurement, disturbance_class
from systems.lmi import default_disturbance_model, design_dob_gains
from systems.lmi_peak import WINDOWS, DisturbanceClass, _ChannelLP, linear_loop, peak_statement, window_sums

T = 0.01
RNG = np.random.default_rng(3)


def test_window_sums_count_the_windows_that_begin_before_the_first_sample():
    delta = RNG.normal(size=(50, 2))
    sums = window_sums(delta, (1, 3, 8))
    for column, L in enumerate((1, 3, 8)):
        padded = np.vstack([np.zeros((L - 1, 2)), delta])          # the signal is 0 before its first row
        expected = np.max(np.abs([padded[k:k + L].sum(axis=0) for k in range(len(padded) - L + 1)]), axis=0)
        np.testing.assert_allclose(sums[:, column], expected, rtol=1e-12)


def _worst_sequence(h: np.ndarray, windows, bounds) -> np.ndarray:
    """The maximiser of sum h d over the window constraints (d itself the variable, SciPy's HiGHS)."""
    H = len(h)
    rows = [sparse.csr_matrix(np.array([[1.0 if k <= m < k + L else 0.0 for m in range(H)]
                                        for k in range(H - L + 1)])) for L in windows]
    A_ub = sparse.vstack(rows + [-row for row in rows])
    b_ub = np.concatenate([np.full(H - L + 1, b) for L, b in zip(windows, bounds)] * 2)
    result = linprog(-h / np.max(np.abs(h)), A_ub=A_ub, b_ub=b_ub, bounds=[(None, None)] * H, method="highs",
                     options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10})
    assert result.status == 0
    return result.x


def test_the_channel_lp_is_the_l1_norm_without_windows_and_matches_another_formulation_with_them():
    H = 60
    h = np.exp(-0.1 * np.arange(H)) * np.cos(0.3 * np.arange(H))        # an oscillating impulse response
    upper, lower = _ChannelLP(H, (1,), np.array([0.2])).peak(h)
    assert upper == pytest.approx(0.2 * np.sum(np.abs(h)), rel=1e-9) and lower == pytest.approx(upper, rel=1e-9)
    windows, bounds = (1, 2, 4, 8), np.array([0.2, 0.25, 0.3, 0.35])    # sums over long windows nearly cancel
    upper, lower = _ChannelLP(H, windows, bounds).peak(h)
    assert lower <= upper <= lower * (1 + 1e-9)                          # the dual bound is the optimum
    assert upper == pytest.approx(channel_lp(h, windows, bounds), rel=1e-7)
    d = _worst_sequence(h, windows, bounds)
    assert np.all(window_sums(d[::-1][:, None], windows)[0] <= bounds * (1 + 1e-8))   # in the class
    assert float(h @ d) == pytest.approx(upper, rel=1e-7)                # ... and it attains the bound
    assert upper < 0.5 * 0.2 * np.sum(np.abs(h))                         # the windows halve the l1 bound here


@pytest.fixture(scope="module")
def one_joint():
    """A one-joint double integrator's vertex design and a class with windows."""
    Phi = np.array([[1.0, T], [0.0, 1.0]])
    Gamma = np.array([[0.5 * T * T], [T]])
    Wf, Uf, K2, V2, K3 = default_disturbance_model(Gamma, 0.5)
    design = design_dob_gains(Phi, Gamma, Wf, Uf, K2, V2, tau_max=5.0, wbar=0.5, dbar=0.1, K3=K3)
    cls = DisturbanceClass(wbar=np.array([0.4]), window_bounds=np.array([[0.08, 0.1, 0.12, 0.14, 0.16, 0.18, 0.2]]),
                           ebar=1e-6, windows=WINDOWS, rbar=1e-5)
    return design, cls, peak_statement(design, cls)


def _simulate(design, delta: np.ndarray, r: np.ndarray | None = None) -> np.ndarray:
    """|e(k)| of the linear loop from x(0) = 0 driven by delta (and r along the unmatched direction)."""
    A, B_w, B_d, B_e, C = linear_loop(design)
    x, out = np.zeros(A.shape[0]), []
    Pi = np.array([T, -0.5 * T * T]) / np.hypot(T, 0.5 * T * T)
    for k in range(len(delta)):
        x = A @ x + B_d @ delta[k] + (np.concatenate([Pi * r[k], [0.0]]) if r is not None else 0.0)
        out.append(np.abs(C @ x))
    return np.array(out)[:, 0]


def test_the_peak_is_attained_by_the_lp_worst_case_and_never_exceeded_in_the_class(one_joint):
    design, cls, statement = one_joint
    A, B_w, B_d, B_e, C = linear_loop(design)
    H = statement.horizon
    h = np.array([(C @ np.linalg.matrix_power(A, m) @ B_d)[0, 0] for m in range(H)])
    d = _worst_sequence(h, cls.windows, cls.window_bounds[0])
    errors = _simulate(design, d[::-1][:, None])                       # d(m) acts m samples before the end
    assert errors[-1] == pytest.approx(statement.lp_upper[0, 0], rel=1e-7)
    # random inputs of the class (a random sequence scaled into every window bound) and the largest r
    for _ in range(5):
        delta = RNG.normal(size=(N_SAMPLES, 1)).cumsum(axis=0) * 0.01
        delta *= np.min(cls.window_bounds[0] / np.maximum(window_sums(delta, cls.windows)[0], 1e-300))
        r = np.full(N_SAMPLES, cls.rbar)
        assert np.max(_simulate(design, delta, r)) <= statement.peak[0] * (1 + 1e-12)
    assert statement.tight[0] <= statement.ellipsoid[0] and statement.tight[0] <= 1.01 * statement.peak[0]


def test_the_exported_statement_rechecks_with_numpy_and_scipy_alone(one_joint):
    design, cls, statement = one_joint
    data = json.loads(json.dumps({**design.to_json_dict(), "peak": statement.to_json_dict()}))
    assert recheck_peak(data) == []
    for path, factor, word in ((("peak_per_joint", 0), 0.5, "peak_per_joint"), (("rho",), 0.9, "rho"),
                               (("lp_upper", 0, 0), 0.9, "LP of joint 0")):
        bad = json.loads(json.dumps(data))
        target = bad["peak"]
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] *= factor
        assert any(failure.startswith(word) for failure in recheck_peak(bad)), (path, recheck_peak(bad))
    bad = json.loads(json.dumps(data))
    bad["peak"]["class"]["window_bounds"][0][3] *= 0.5                  # the class is not what the LP used
    assert any(failure.startswith("LP of joint 0") for failure in recheck_peak(bad))


def _peak_record(run_kwargs: dict, measured_on: dict) -> dict:
    """check_peak of the run ``synthetic_run(**run_kwargs)`` for the class measured (x 1.25) on the run
    ``synthetic_run(**measured_on)``, with make_design()'s certificate (P2 raised so the loop contracts in
    its norm)."""
    design = make_design()
    design.P2 = np.array([[50.0]])
    log, reference, t, _ = synthetic_run(**measured_on)
    cls = disturbance_class(class_measurement(log, reference, MODEL, design, 0), 1.25)
    statement = peak_statement(design, cls)
    log, reference, t, _ = synthetic_run(**run_kwargs)
    record = check_run(log, reference, t, MODEL, design)
    return check_peak(log, reference, MODEL, design, record, statement, record["reasons"])


def test_a_run_inside_the_class_meets_the_peak_statement():
    record = _peak_record({"xi0": (0.001, 0.0)}, {"xi0": (0.001, 0.0), "delta": 0.03 * np.sin(0.05 * np.arange(N_SAMPLES))})
    assert record["reasons"] == [] and record["max_ratio_error_to_bound"] <= 1.0
    assert record["linear_check"].startswith("design")                 # tau_max 100 N m: never reached on E


def test_a_run_whose_disturbance_leaves_the_class_is_reported_not_certified_with_the_joint_and_window():
    """The class measured on a run with delta = 0.01 sin(0.05 k); the checked run has 0.02 sin(0.05 k):
    its window sums are 2x the measured ones, beyond the 1.25 margin (hypothesis (p3))."""
    quiet = {"xi0": (0.001, 0.0), "delta": 0.01 * np.sin(0.05 * np.arange(N_SAMPLES))}
    record = _peak_record({"xi0": (0.001, 0.0)}, quiet)
    assert len(record["reasons"]) == 1 and record["reasons"][0].startswith("(p3)")
    assert "joint 0: |delta_0| reached" in record["reasons"][0]
    assert "the sum of delta_0 over 64 samples reached" in record["reasons"][0]
