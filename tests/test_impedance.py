"""Impedance blocks in the diagram: LQR baseline vs scipy's DARE, ports, shared exploration."""
import numpy as np
import pytest
import scipy.linalg

from diagrams.wiring.cartesian import build_cartesian_diagram
from diagrams.config import CartesianConfig
from diagrams.run.simulate import run_cartesian
from systems.exosystem import ExosystemConfig
from systems.impedance import LqrImpedance
from systems.qlearning import ExplorationConfig, LearnerConfig

T = 0.01


def scipy_discounted_gain(Ae, Be, gamma, S=1.0, R=0.2):
    """Independent reference: DARE of (sqrt(g) A, sqrt(g) B) with A = blkdiag(Ae, 1), Sbar of eq. (13)."""
    A = np.array([[Ae, 0.0], [0.0, 1.0]])
    B = np.array([[Be], [0.0]])
    Q = np.array([[S, -S], [-S, S]])
    As, Bs = np.sqrt(gamma) * A, np.sqrt(gamma) * B
    P = scipy.linalg.solve_discrete_are(As, Bs, Q, np.array([[R]]))
    return np.linalg.solve(R + Bs.T @ P @ Bs, Bs.T @ P @ As).reshape(-1)


@pytest.mark.parametrize("gamma", [0.99, 0.95, 0.999])
def test_lqr_block_gain_equals_scipy_dare_every_sample(gamma):
    config = CartesianConfig(duration=3.0, learner=LearnerConfig(gamma=gamma))
    result = run_cartesian(config)
    Ce = result.lqr.Ce
    Ke = result.lqr.Ke
    for k in range(0, len(result.t), 7):
        for axis in range(2):
            Ae = 1.0 - T * Ke[k, axis] / Ce[k, axis]
            Be = -T / Ce[k, axis]
            expected = scipy_discounted_gain(Ae, Be, gamma)
            np.testing.assert_allclose(result.lqr.gain[k, axis], expected, rtol=1e-8, atol=1e-8)


def test_lqr_gain_matches_spec_expectation_at_ce_011():
    """docs/theory.md §4 sets expectations: L1 ~ -1.64, L2 ~ +1.96, pole ~ 0.81 at gamma = 0.99, Ce = 0.11."""
    block = LqrImpedance(ExosystemConfig(), LearnerConfig(gamma=0.99), ExplorationConfig(), T)
    Ae, Be = 1 - T * 0.4 / 0.11, -T / 0.11
    L, _ = block.lqr(Ae, Be)
    L = np.asarray(L).reshape(-1)
    assert L[0] == pytest.approx(-1.64, abs=0.01) and L[1] == pytest.approx(1.96, abs=0.01)
    assert Ae - Be * L[0] == pytest.approx(0.81, abs=0.01)


def test_ports_and_shared_exploration():
    diagram, handles = build_cartesian_diagram(CartesianConfig(duration=1.0))
    learned, lqr = handles.learned.impedance, handles.lqr.impedance
    for block in (learned, lqr):
        assert block.GetOutputPort("interaction_force").size() == 2
        assert block.GetOutputPort("gain").size() == 4
        assert block.GetOutputPort("cost_to_go").size() == 2
    assert lqr.GetInputPort("oracle").size() == 4
    # both blocks draw the same unit exploration sequence w(k)
    for k in (0, 5, 1234):
        np.testing.assert_array_equal(learned._signal.unit(k), lqr._signal.unit(k))


def test_exploration_off_and_zero_initial_gain_keep_environment_at_rest():
    """docs/theory.md §4: L0 = 0 with x(0) = 0 keeps the tip at rest until learning starts."""
    config = CartesianConfig(duration=0.5, exploration=ExplorationConfig(kind="none"),
                             learner=LearnerConfig(warmup_steps=1000))
    result = run_cartesian(config, include_lqr=False)
    assert np.all(result.learned.force == 0.0) and np.all(result.learned.position == 0.0)
