"""What adapting buys: the constant-impedance baselines and the fixed-gain blocks against independent references.

References built here: the criterion J_k(K) = eta0' P_k eta0 by SciPy's ``solve_discrete_lyapunov`` of the
discounted closed loop, the oracle's by SciPy's DARE (``tests/scipy_oracles.py``; contact mode with the cross
term), the constant-gain loop under exploration by ``scipy.signal.lfilter``. No number is copied from elsewhere:
every expected value is computed in this file.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg
from scipy.signal import lfilter

from diagrams.config import ConfigError, EnvironmentConfig, ScenarioConfig, config_from_dict
from diagrams.results.baselines import CRITERION_STRIDE, cascade_baselines
from diagrams.results.metrics import stage_costs as logged_stage_costs
from diagrams.run.simulate import run_cartesian
from scipy_oracles import cartesian_lqr_gain, contact_oracle_gain
from systems.constant_policy import constant_baselines, criterion, plant_radius, policy_entry
from systems.exosystem import ExosystemConfig
from systems.fixed_impedance import SampledContact, contact_baseline_problem
from systems.impedance import FixedImpedance, LearnerDivergedError
from systems.position_learner import FixedPositionPolicy
from systems.contact_learning import ContactConfig
from systems.qlearning import EnvironmentGuess, ExplorationConfig, ExplorationSignal, LearnerConfig
from systems.sampled_cascade import SampledCascade, cascade_baseline_problem, twin_costs

T, S, R, GAMMA, SIGMA0 = 0.01, 1.0, 0.2, 0.99, 0.05


def paper_profile(n: int, k0: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (69) at samples k0 .. k0 + n - 1: Ce = 0.11 + 0.1 sin(5e-4 k), Ke = 0.4."""
    k = np.arange(k0, k0 + n)
    return 0.11 + 0.1 * np.sin(5e-4 * k), np.full(n, 0.4)


def cascade_problem(Ce, Ke, unit=None, exploration=None) -> SampledCascade:
    n = len(Ce)
    unit = np.zeros(n) if unit is None else unit
    return SampledCascade(Ce, Ke, np.full((n, 1), SIGMA0), unit, T, S, R, GAMMA,
                          exploration if exploration is not None else ExplorationConfig(kind="none"))


def lyapunov_criterion(Ce, Ke, L) -> np.ndarray:
    """eta0' P eta0 of fe = -L eta in each frozen cascade environment, P = Qc + gamma Acl' P Acl by SciPy
    (inf where sqrt(gamma) rho(Acl) >= 1: no finite discounted cost)."""
    eta0 = np.array([0.0, SIGMA0])
    s = np.array([[1.0, -1.0]])
    values = []
    for c, k in zip(Ce, Ke):
        A = np.array([[1.0 - T * k / c, 0.0], [0.0, 1.0]])
        B = np.array([[-T / c], [0.0]])
        Acl = A - B @ np.atleast_2d(L)
        if math.sqrt(GAMMA) * np.max(np.abs(np.linalg.eigvals(Acl))) >= 1.0:
            values.append(math.inf)
            continue
        Qc = S * s.T @ s + R * np.atleast_2d(L).T @ np.atleast_2d(L)
        P = scipy.linalg.solve_discrete_lyapunov(math.sqrt(GAMMA) * Acl.T, Qc)
        values.append(float(eta0 @ P @ eta0))
    return np.array(values)


def dare_criterion(Ce, Ke) -> np.ndarray:
    """eta0' P* eta0 of the oracle in each frozen cascade environment (SciPy's DARE, discounted)."""
    eta0 = np.array([0.0, SIGMA0])
    values = []
    for c, k in zip(Ce, Ke):
        A = math.sqrt(GAMMA) * np.array([[1.0 - T * k / c, 0.0], [0.0, 1.0]])
        B = math.sqrt(GAMMA) * np.array([[-T / c], [0.0]])
        P = scipy.linalg.solve_discrete_are(A, B, S * np.array([[1.0, -1.0], [-1.0, 1.0]]), np.array([[R]]))
        values.append(float(eta0 @ P @ eta0))
    return np.array(values)


# ------------------------------------------------------------------------------------------------
# the criterion, the oracle's, stability
# ------------------------------------------------------------------------------------------------
def test_cascade_criterion_equals_scipy_lyapunov_and_the_oracle_equals_scipy_dare():
    """J_k(K) of the library (vec(P) solve) against SciPy's discrete Lyapunov solver for three gains, and the
    oracle's sum against SciPy's DARE value matrices; rtol 1e-9 (both solve well-conditioned 2 x 2 problems to
    round-off; the cascade's P is O(1e-2) here). A gain unstable at low damping has an infinite criterion."""
    Ce, Ke = paper_profile(2000, 8000)          # includes the damping minimum Ce = 0.01 at k = 9425
    problem = cascade_baseline_problem(cascade_problem(Ce, Ke), slice(0, 2000), stride=20)
    index = np.arange(0, 2000, 20)
    for L in ([-1.3, 1.6], [-0.5, 1.0], [-1.0, 1.5]):
        expected = lyapunov_criterion(Ce[index], Ke[index], np.array(L))
        np.testing.assert_allclose(criterion(problem.profile, -np.array(L), GAMMA, problem.eta0), expected, rtol=1e-9)
    np.testing.assert_allclose(criterion(problem.profile, problem.oracle, GAMMA, problem.eta0),
                               dare_criterion(Ce[index], Ke[index]), rtol=1e-9)
    unstable = criterion(problem.profile, np.array([1.642, -1.962]), GAMMA, problem.eta0)
    assert np.isinf(unstable).any() and np.isinf(lyapunov_criterion(Ce[index], Ke[index],
                                                                    np.array([-1.642, 1.962]))).any()


def test_instability_flag_on_a_gain_constructed_unstable():
    """Constant environment Ce = 0.05, Ke = 0.4 (Ae = 0.92, Be = -0.2) and L1 chosen so that the plant's closed
    loop pole Ae - Be L1 is -1.1: flagged unstable with radius 1.1, no realized cost; L1 giving pole 0.5 is
    stable with radius 0.5."""
    n = 300
    Ce, Ke = np.full(n, 0.05), np.full(n, 0.4)
    Ae, Be = 1.0 - T * 0.4 / 0.05, -T / 0.05
    problem = cascade_baseline_problem(cascade_problem(Ce, Ke), slice(0, n), stride=10)
    for pole, stable in ((-1.1, False), (0.5, True)):
        L = np.array([(Ae - pole) / Be, 0.3])
        entry = policy_entry(problem, -L, problem.oracle_criterion(), None)
        assert entry["stable"] is stable
        assert entry["max_spectral_radius"] == pytest.approx(abs(pole), rel=1e-12)
        np.testing.assert_allclose(plant_radius(problem.plant, -L), abs(pole), rtol=1e-12)
    table = constant_baselines(problem)
    assert all(row["stable"] for row in table.values())          # every design for a frozen medium is stable


def test_paper_default_baselines_against_independent_references():
    """The paper's profile over one period (samples 12566..25131, every 100th here: SciPy's DARE takes ~13 ms
    per sample; the runs use every 10th, the same code): the best constant in hindsight
    is no worse than any gain of a grid around it in SciPy's criterion (rtol 1e-9: Nelder-Mead's 1e-10), its
    ratio is SciPy's sum over SciPy's oracle sum; the mean-environment design (SciPy's DARE at the window's
    mean) has a closed-loop pole of modulus > 1 where the damping is lowest, and is reported unstable; every
    misestimated design's ratio is SciPy's Lyapunov sum over the oracle's."""
    Ce, Ke = paper_profile(12566, 12566)
    stride = 10 * CRITERION_STRIDE
    problem = cascade_baseline_problem(cascade_problem(Ce, Ke), slice(0, 12566), stride=stride)
    table = constant_baselines(problem)
    index = np.arange(0, 12566, stride)
    oracle = dare_criterion(Ce[index], Ke[index]).sum()
    best = np.array(table["best_constant"]["gain"])
    best_J = lyapunov_criterion(Ce[index], Ke[index], best).sum()
    assert table["best_constant"]["oracle_criterion_ratio"] == pytest.approx(best_J / oracle, rel=1e-9)
    assert best_J / oracle > 1.0
    steps = np.linspace(-0.01, 0.01, 5)
    for d1 in steps:
        for d2 in steps:
            assert lyapunov_criterion(Ce[index], Ke[index], best + [d1, d2]).sum() >= best_J * (1 - 1e-9)
    mean = cartesian_lqr_gain(float(np.mean(Ce)), 0.4, T, S, R, GAMMA)
    np.testing.assert_allclose(table["mean_environment"]["gain"], mean, rtol=1e-8)
    low = np.argmin(Ce)
    pole = abs(1.0 - T * 0.4 / Ce[low] + T / Ce[low] * mean[0])
    assert pole > 1.0
    entry = table["mean_environment"]
    assert entry["stable"] is False and entry["realized_cost_ratio"] is None
    assert entry["max_spectral_radius"] == pytest.approx(pole, rel=1e-9)
    for factor in (0.2, 0.5, 2.0, 5.0):
        row = table[f"misestimated_x{factor:g}"]
        L = cartesian_lqr_gain(factor * float(np.mean(Ce)), factor * 0.4, T, S, R, GAMMA)
        np.testing.assert_allclose(row["gain"], L, rtol=1e-8)
        J = lyapunov_criterion(Ce[index], Ke[index], L).sum()
        assert (row["oracle_criterion_ratio"] is None) == (not np.isfinite(J))
        if np.isfinite(J):
            assert row["oracle_criterion_ratio"] == pytest.approx(J / oracle, rel=1e-9)


def test_contact_criterion_with_the_cross_term_against_scipy():
    """Contact mode's oracle criterion (sum of eta0' P* eta0 of the cross-term DARE, SciPy's ``s=N``) and a
    constant K's (SciPy's Lyapunov of a = K eta with the cross-term stage cost), rtol 1e-8 (the medium's
    scale: P ~ 1e-5 .. 1e-3 with R 4e-8)."""
    n, S_c, R_c, sigma = 400, 1.0, 4e-8, 0.006
    k = np.arange(n)
    Ce, Ke = 10.0 + 8.0 * np.sin(2e-2 * k), np.full(n, 500.0)
    sampled = SampledContact(Ce, Ke, np.zeros(n), np.full((n, 1), sigma), T, S_c, R_c, GAMMA)
    problem = contact_baseline_problem(sampled, slice(0, n), stride=20)
    eta0 = np.array([0.0, sigma])
    oracle_sum, K_sum = 0.0, 0.0
    K = np.array([0.05, 0.9])
    for i in range(0, n, 20):
        fx, fa = Ce[i] / T - Ke[i] / 2.0, -(Ce[i] / T + Ke[i] / 2.0)
        Q = S_c * np.array([[1.0, -1.0], [-1.0, 1.0]])
        Q[0, 0] += R_c * fx * fx
        N = np.array([[R_c * fx * fa], [0.0]])
        Ra = np.array([[R_c * fa * fa]])
        A, B = np.array([[0.0, 0.0], [0.0, 1.0]]), np.array([[1.0], [0.0]])
        g = math.sqrt(GAMMA)
        P = scipy.linalg.solve_discrete_are(g * A, g * B, Q, Ra, s=N)
        oracle_sum += eta0 @ P @ eta0
        np.testing.assert_allclose(problem.oracle[i // 20], contact_oracle_gain(Ce[i], Ke[i], T, S_c, R_c, GAMMA),
                                   rtol=1e-8)
        Acl = A + B @ K[None, :]
        Qc = Q + N @ K[None, :] + (N @ K[None, :]).T + K[:, None] @ Ra @ K[None, :]
        K_sum += eta0 @ scipy.linalg.solve_discrete_lyapunov(g * Acl.T, Qc) @ eta0
    assert problem.oracle_criterion() == pytest.approx(oracle_sum, rel=1e-8)
    assert float(np.sum(criterion(problem.profile, K, GAMMA, problem.eta0))) == pytest.approx(K_sum, rel=1e-8)


# ------------------------------------------------------------------------------------------------
# the realized cost: the fixed-gain twin
# ------------------------------------------------------------------------------------------------
def test_twin_costs_of_a_constant_gain_equal_an_lfilter_rollout():
    """Constant medium, exploration "white" (a constant amplitude std, no scheduler): the twin's x follows
    x(k+1) = (Ae - Be L1) x + Be (-L2 sigma + sqrt(3) std w(k)), a first-order filter (SciPy's lfilter); its
    stage cost S (x - sigma)^2 + R fe^2 agrees to rtol 1e-10 (round-off of 2000 recursions)."""
    n, Ce, Ke = 2000, 0.08, 0.5
    exploration = ExplorationConfig(kind="white", std=0.02)
    unit = np.array([ExplorationSignal(exploration, 1).unit(k)[0] for k in range(n)])
    problem = cascade_problem(np.full(n, Ce), np.full(n, Ke), unit, exploration)
    L = np.array([-1.2, 1.7])
    Ae, Be = 1.0 - T * Ke / Ce, -T / Ce
    drive = -L[1] * SIGMA0 + 0.02 * unit
    x = np.concatenate([[0.0], lfilter([Be], [1.0, -(Ae - Be * L[0])], drive)])[:n]
    fe = -L[0] * x + drive
    np.testing.assert_allclose(twin_costs(problem, L), S * (x - SIGMA0) ** 2 + R * fe ** 2, rtol=1e-10)


def test_twin_of_the_oracle_reproduces_the_lqr_twin_of_the_diagram():
    """The numpy twin with the logged LQR gains and its own scheduler reproduces the Drake LQR twin's stage
    costs on a 5 s run of the Cartesian diagram (rtol 1e-9: the blocks' dot products round differently in the
    last bit; measured 2e-16)."""
    config = dataclasses.replace(ScenarioConfig(), duration=5.0)
    result = run_cartesian(config)
    n = len(result.t)
    signal = ExplorationSignal(config.exploration, 2)
    logged = logged_stage_costs(result.lqr, result.sigma, S, R, config.exosystem.Ud_matrix)
    for axis in range(2):
        unit = np.array([signal.unit(k)[axis] for k in range(n)])
        sampled = SampledCascade(result.lqr.Ce[:, axis], result.lqr.Ke[:, axis], result.sigma[:, axis], unit, T, S,
                                 R, GAMMA, config.exploration)
        np.testing.assert_allclose(twin_costs(sampled, result.lqr.gain[:, axis]), logged[:, axis], rtol=1e-9)


# ------------------------------------------------------------------------------------------------
# the fixed-gain blocks
# ------------------------------------------------------------------------------------------------
def fixed_config(duration: float, design=None, gain=None, environment=None) -> ScenarioConfig:
    learner = LearnerConfig(method="fixed", fixed_design=design, fixed_gain=gain)
    return ScenarioConfig(duration=duration, learner=learner,
                          environment=environment if environment is not None else EnvironmentConfig())


def test_fixed_design_logs_scipys_dare_gain_at_every_sample_and_its_cost_ratio_is_its_twins():
    """A 5 s Cartesian run of ``learner.method = "fixed"`` designed for {Ke 0.8, Ce 0.22} on a constant medium
    (Ce 0.11, Ke 0.4, so the run's mean environment is the guess / 2): the logged gain equals SciPy's DARE gain of
    the guess at every sample (rtol 1e-9), and the run's realized cost over the LQR twin (window) equals the
    numpy twin's ``misestimated_x2`` (same gain, rtol 1e-9): the baseline is the block, simulated twice."""
    environment = EnvironmentConfig(kind="constant", Ce_offset=0.11, Ke=0.4)
    config = fixed_config(5.0, design={"Ke": 0.8, "Ce": 0.22}, environment=environment)
    result = run_cartesian(config)
    expected = cartesian_lqr_gain(0.22, 0.8, T, S, R, GAMMA)
    np.testing.assert_allclose(result.learned.gain, np.broadcast_to(expected, result.learned.gain.shape), rtol=1e-9)
    tables = cascade_baselines(result)
    for axis in ("x", "y"):
        row, learned = tables[axis]["misestimated_x2"], tables[axis]["learned_loop"]
        assert learned["method"] == "fixed" and learned["stable"] is True
        np.testing.assert_allclose(row["gain"], expected, rtol=1e-9)
        assert learned["realized_cost_ratio"] == pytest.approx(row["realized_cost_ratio"], rel=1e-9)
        assert learned["oracle_criterion_ratio"] == pytest.approx(row["oracle_criterion_ratio"], rel=1e-9)


def test_fixed_position_policy_gain_equals_scipys_cross_term_dare_gain():
    """Contact mode's constant policy designed for {Ke 500, Ce 10} outputs SciPy's cross-term DARE gain
    (rtol 1e-8) on its gain port; a given gain is output as given."""
    learner = LearnerConfig(method="fixed", fixed_design={"Ke": 500.0, "Ce": 10.0}, S=1.0, R=4e-8)
    exosystem = ExosystemConfig(sigma0=((0.006,), (0.006,)))
    contact = ContactConfig(exploration_f_max_hz=3.0)
    block = FixedPositionPolicy(exosystem, contact, T, learner)
    context = block.CreateDefaultContext()
    expected = contact_oracle_gain(10.0, 500.0, T, 1.0, 4e-8, GAMMA)
    np.testing.assert_allclose(block.GetOutputPort("gain").Eval(context), np.tile(expected, 2), rtol=1e-8)
    given = FixedPositionPolicy(exosystem, contact, T, LearnerConfig(method="fixed", fixed_gain=(0.1, 0.8)))
    np.testing.assert_array_equal(given.GetOutputPort("gain").Eval(given.CreateDefaultContext()), [0.1, 0.8] * 2)


def test_a_destabilising_constant_stops_with_the_documented_error_not_nan():
    """A given gain with the plant pole at -1.5 in a constant medium (Ae = 0.92, Be = -0.2): the run stops with
    LearnerDivergedError naming the gain once |x| exceeds learner.max_state, after a few dozen samples."""
    environment = EnvironmentConfig(kind="constant", Ce_offset=0.05, Ke=0.4)
    L1 = (0.92 + 1.5) / -0.2
    with pytest.raises(LearnerDivergedError, match=r"FixedImpedance axis 0 .*learner.fixed_gain"):
        run_cartesian(fixed_config(2.0, gain=(L1, 0.0), environment=environment))


def test_fixed_impedance_refuses_a_learning_config():
    with pytest.raises(ValueError, match="method 'fixed'"):
        FixedImpedance(ExosystemConfig(), LearnerConfig(), ExplorationConfig(), T)


# ------------------------------------------------------------------------------------------------
# configuration
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("learner, message", [
    ({"method": "fixed", "fixed_design": {"Ke": "0.8", "Ce": 0.22}},
     'learner.fixed_design.Ke: expected a number, got the string "0.8"'),
    ({"method": "fixed", "fixed_design": {"Ke": True, "Ce": 0.22}},
     "learner.fixed_design.Ke: expected a number, got the boolean true"),
    ({"method": "fixed", "fixed_design": {"Ke": 0.8, "ce": 0.22}}, "learner.fixed_design: unknown key 'ce'"),
    ({"method": "fixed", "fixed_design": {"Ke": 0.8}}, "learner.fixed_design.Ce: missing"),
    ({"method": "fixed", "fixed_design": {"Ke": 0.8, "Ce": 0.0}}, "learner.fixed_design.Ce: expected a finite number > 0"),
    ({"method": "fixed", "fixed_design": [0.8, 0.22]}, "learner.fixed_design: expected an object"),
    ({"method": "fixed"}, "learner.method 'fixed' needs fixed_gain"),
    ({"method": "fixed", "fixed_gain": [-1.4, 1.9], "fixed_design": {"Ke": 0.8, "Ce": 0.22}},
     "learner.fixed_gain and fixed_design are exclusive"),
    ({"fixed_gain": [-1.4, 1.9]}, "learner.fixed_gain is only used by method 'fixed'"),
    ({"method": "fixed", "fixed_gain": [-1.4, 1.9, 0.0]}, "learner.fixed_gain must have 1 + m = 2 entries"),
    ({"method": "fixed", "fixed_gain": ["-1.4", 1.9]}, 'learner.fixed_gain[0]: expected a number, got the string'),
])
def test_fixed_method_configuration_refusals(learner, message):
    with pytest.raises(ConfigError) as error:
        config_from_dict(ScenarioConfig, {"learner": learner}, source="config.json")
    assert str(error.value).startswith(f"config.json: {message}"), str(error.value)


def test_fixed_design_round_trips_through_the_configuration():
    config = config_from_dict(ScenarioConfig, {"learner": {"method": "fixed", "fixed_design": {"Ke": 0.8, "Ce": 0.22}}})
    assert config.learner.fixed_design == EnvironmentGuess(0.8, 0.22)
    again = config_from_dict(ScenarioConfig, {"learner": {"fixed_design": {"Ce": 0.3}}}, base=config)
    assert again.learner.fixed_design == EnvironmentGuess(0.8, 0.3)


# ------------------------------------------------------------------------------------------------
# the sampled contact medium and the study (smoke)
# ------------------------------------------------------------------------------------------------
def test_oracle_twin_on_the_sampled_medium_is_the_numpy_sampled_model():
    """On the sampled contact medium (no arm) the oracle twin's logged x and force equal the sampled model's
    rollout of the same oracle gains under the learner's logged exploration and the reference limits
    (``systems.fixed_impedance.stage_costs``): rtol 1e-9 (round-off of 600 recursions)."""
    from diagrams.studies.adaptation_study import Medium, _rows
    from diagrams.run.monitor import simulate
    from diagrams.wiring.sampled_contact import build_sampled_contact_diagram
    from systems.fixed_impedance import stage_costs

    medium = Medium("panda", 0.8, 3.0, rate=0.02, periods=1.0)
    config = medium.config()
    diagram, handles = build_sampled_contact_diagram(config, medium.profile())
    simulator, _ = simulate(diagram, config.duration + 0.5 * T, None, monitor=config)
    context, n = simulator.get_context(), medium.n_samples - 1
    oracle, learned = handles.loops["oracle"], handles.loops["learned"]
    x = _rows(oracle.position_log, context, 0, n)[:, 0]
    force = _rows(oracle.force_log, context, 1, n)[:, 0]
    parameters = _rows(oracle.parameters_log, context, 0, n)
    sigma = _rows(handles.sigma_log, context, 0, n)
    contact, learner = config.contact, config.learner
    sampled = SampledContact(parameters[:, 0], parameters[:, 1], _rows(learned.exploration_log, context, 0, n)[:, 0],
                             sigma, T, learner.S, learner.R, learner.gamma, max_step=contact.max_step_m,
                             max_step_change=contact.max_step_change_m)
    gains = _rows(oracle.gain_log, context, 0, n)
    for k in range(0, n, 97):
        np.testing.assert_allclose(gains[k], contact_oracle_gain(parameters[k, 0], parameters[k, 1], T, learner.S,
                                                                 learner.R, GAMMA), rtol=1e-8)
    expected = learner.S * (x - sigma[:, 0]) ** 2 + learner.R * force ** 2
    np.testing.assert_allclose(stage_costs(sampled, gains)[:-1], expected[:-1], rtol=1e-9)


def test_adaptation_study_smoke(tmp_path):
    """A tiny study (fast rates, short materials) runs end to end: every row has its baselines, the learner's and
    every constant's entries, ratios >= 1 in the criterion for the constants (the oracle minimises it at every
    sample; tolerance 1e-9), and the figure, the table and the CSV are written."""
    from diagrams.studies.adaptation_report import adaptation_figure, markdown_table, write_csv
    from diagrams.studies.adaptation_study import Medium, run_study

    media = [Medium("paper", 0.91, 10.0, rate=0.02), Medium("panda", 0.8, 10.0, rate=0.02),
             Medium("paper", 0.0, 10.0, kind="materials", segment=300),
             Medium("panda", 0.0, 10.0, kind="materials", segment=300)]
    rows = run_study(media, log=lambda text: None)
    assert len(rows) == len(media) and all("baselines" in row for row in rows)
    for row in rows:
        for name in ("learned_loop", "best_constant", "mean_environment", "misestimated_x0.2", "misestimated_x5"):
            entry = row["baselines"][name]
            if name != "learned_loop" and entry["oracle_criterion_ratio"] is not None:
                assert entry["oracle_criterion_ratio"] >= 1.0 - 1e-9
        assert 0.0 <= row["unstable_fraction"] <= 1.0
    assert adaptation_figure(rows, tmp_path / "a.png").stat().st_size > 10_000
    assert markdown_table(rows).count("\n") == len(rows) + 1
    assert len(write_csv(rows, tmp_path / "a.csv").read_text().splitlines()) == 1 + 7 * len(rows)


def test_the_script_refuses_a_quoted_design_number_in_one_line_and_writes_nothing(tmp_path):
    """``reproduce_paper.py --config`` with ``"Ke": "0.8"`` in ``learner.fixed_design``: exit 2, one ``error:``
    line naming the file and the field, no traceback, no output directory."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "scripts" / "reproduce_paper.py"
    (tmp_path / "config.json").write_text(json.dumps({"learner": {"method": "fixed",
                                                                  "fixed_design": {"Ke": "0.8", "Ce": 0.22}}}))
    process = subprocess.run([sys.executable, str(script), "--config", "config.json", "--out", "out", "--quiet"],
                             cwd=tmp_path, capture_output=True, text=True, timeout=120,
                             env=dict(os.environ, MPLBACKEND="Agg"))
    assert process.returncode == 2 and "Traceback" not in process.stderr
    assert process.stderr.splitlines() == [
        'error: config.json: learner.fixed_design.Ke: expected a number, got the string "0.8"']
    assert not (tmp_path / "out").exists()


def test_alternating_environment_moves_between_two_materials():
    """``environment.kind = "alternating"``: (Ce_offset, Ke) on samples [0, step_k), (Ce_after, Ke_after) on
    [step_k, 2 step_k), and so on; a non-positive segment length is refused naming the field."""
    profile = config_from_dict(ScenarioConfig, {"environment": {"kind": "alternating", "step_k": 3, "Ke": 500.0,
                                                                "Ke_after": 5000.0, "Ce_offset": 10.0,
                                                                "Ce_after": 12.0}}).environment.profile()
    stiffness = [profile(k, 1)[1][0] for k in range(8)]
    assert stiffness == [500.0] * 3 + [5000.0] * 3 + [500.0] * 2
    assert profile(4, 2) == ((12.0, 12.0), (5000.0, 5000.0))
    with pytest.raises(ConfigError, match="environment.step_k"):
        config_from_dict(ScenarioConfig, {"environment": {"kind": "alternating", "step_k": 0}})
