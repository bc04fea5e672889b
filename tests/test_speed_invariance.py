"""The speed work changes no result: the diagrams against independent plain-numpy recomputations.

- Cartesian loop: the learned loop and its LQR twin are re-simulated here as a plain recursion
  (environment eq. 1, exosystem eq. 7, the library's AxisLearner / ExplorationScheduler /
  ExplorationSignal math called directly, the LQR gain from scipy's DARE) and compared with the
  diagram's logs sample by sample (1e-12 absolute: float64 round-off of the same recursion; the
  learned loop's statistics amplify last-bit differences, so this is tight, measured 0).
- Joint loop: the DobController torques in the diagram are recomputed sample by sample from the
  logged inputs with ``DobLaw.step`` (the same fused law, ``DobLaw.evaluate``, that the block runs:
  this checks the block's inputs, timing and observer state, not the law's arithmetic).
- The closed-form LQR of the impedance block equals Drake's DARE (``discounted_lqr_gain``).
"""
import numpy as np
import pytest
import scipy.linalg

from diagrams.config import ScenarioConfig
from diagrams.wiring.full import build_full_diagram, design_controller, nominal_model
from diagrams.run.simulate import run_cartesian
from systems.environment import SinusoidProfile
from systems.exosystem import ExosystemConfig
from systems.qlearning import (AxisLearner, ExplorationScheduler, ExplorationSignal, augmented_system,
                               augmented_weights, discounted_lqr_gain, exogenous_lqr_gain)

DURATION = 6.0


def scipy_gain(Ae, Be, config):
    """Discounted LQR gain from scipy (independent of the library's solvers)."""
    g = config.learner.gamma
    Wd, Ud = config.exosystem.Wd_matrix, config.exosystem.Ud_matrix
    A, B = augmented_system(Ae, Be, Wd)
    Sbar, R = augmented_weights(config.learner.S, config.learner.R, Ud)
    As, Bs = np.sqrt(g) * A, np.sqrt(g) * B
    P = scipy.linalg.solve_discrete_are(As, Bs, Sbar, R)
    return np.linalg.solve(R + Bs.T @ P @ Bs, Bs.T @ P @ As).reshape(-1)


def recompute_cartesian(config, n_steps):
    """Plain recursion of both loops; returns dict of (N, ...) arrays like the diagram's logs."""
    T, n = config.T, config.exosystem.n_axes
    e = config.environment
    profile = SinusoidProfile(e.Ce_offset, e.Ce_amplitude, e.Ce_rate, e.Ke)
    Wd = config.exosystem.Wd_matrix
    signal = ExplorationSignal(config.exploration, n)
    learner = AxisLearner(config.learner, Wd, config.exosystem.Ud_matrix)
    scheduler = ExplorationScheduler(config.exploration)
    sigma = np.array(config.exosystem.sigma0, dtype=float)
    out = {}
    for kind in ("learned", "lqr"):
        x = np.array(e.x0, dtype=float)
        sig = sigma.copy()
        states = [learner.initial_state() for _ in range(n)]
        sched = [scheduler.initial_state() for _ in range(n)]
        prev = None
        xs, fes, Ls = [], [], []
        for k in range(n_steps):
            Ce, Ke = profile(k, n)
            Ae = [1.0 - T * Ke[i] / Ce[i] for i in range(n)]
            Be = [-T / Ce[i] for i in range(n)]
            w = signal.unit(k)
            etas = [np.concatenate(([x[i]], sig[i])) for i in range(n)]
            if kind == "learned":
                gains = [learner.gain(states[i]) for i in range(n)]
            else:
                gains = [scipy_gain(Ae[i], Be[i], config) for i in range(n)]
            fe = np.array([-(gains[i] @ etas[i]) + scheduler.amplitude(sched[i]) * w[i] for i in range(n)])
            xs.append(x.copy()); fes.append(fe); Ls.append(np.array(gains))
            if prev is not None:
                eta_prev, fe_prev = prev
                for i in range(n):
                    if kind == "learned":
                        states[i] = learner.update(states[i], eta_prev[i], fe_prev[i], etas[i])
                    sched[i] = scheduler.update(sched[i], eta_prev[i][0], fe_prev[i], etas[i][0])
            prev = (etas, fe)
            x = np.array([Ae[i] * x[i] + Be[i] * fe[i] for i in range(n)])
            sig = sig @ Wd.T
        out[kind] = {"position": np.array(xs), "force": np.array(fes), "gain": np.array(Ls)}
    return out


def test_cartesian_loops_equal_independent_recursion():
    config = ScenarioConfig(duration=DURATION)
    result = run_cartesian(config)
    expected = recompute_cartesian(config, len(result.t))
    for kind, log in (("learned", result.learned), ("lqr", result.lqr)):
        for name in ("position", "force", "gain"):
            # 1e-12: round-off of the same float64 operations (no integrator on the Cartesian side)
            np.testing.assert_allclose(getattr(log, name), expected[kind][name], rtol=0, atol=1e-12,
                                       err_msg=f"{kind} {name}")


def test_dob_torques_equal_reference_law():
    config = ScenarioConfig(duration=3.0)
    model = nominal_model(config)
    design = design_controller(config, model, 1.0, 0.58)
    diagram, handles = build_full_diagram(config, design, model, ("dob", "no_dob"), include_lqr=False)
    from diagrams.run.simulate import configure_integrator
    from pydrake.systems.analysis import Simulator

    simulator = Simulator(diagram)
    configure_integrator(simulator, config)
    simulator.AdvanceTo(config.duration)
    context = simulator.get_context()
    reference = handles.reference_log.FindLog(context).data().T
    for name in ("dob", "no_dob"):
        loop = handles.loops[name]
        law = loop.controller.law
        state = loop.state_log.FindLog(context).data().T
        interaction = loop.interaction_log.FindLog(context).data().T
        torque = loop.torque_log.FindLog(context).data().T[1:]          # value of sample k logged at (k+1)T
        b = np.zeros(law.m)
        n = len(torque) - 1
        for k in range(n):
            step = law.step(b, state[k], reference[k], reference[k + 1], interaction[k])
            # 1e-12 N m on torques of ~1 N m: the block and DobLaw.step run the same fused law on the
            # same doubles (the loggers keep them exactly), so only float64 round-off of another
            # evaluation order could differ; measured difference 0
            np.testing.assert_allclose(step.torque, torque[k], rtol=0, atol=1e-12, err_msg=f"{name} k={k}")
            if law.use_observer:
                b = step.b_next


@pytest.mark.parametrize("exosystem", [ExosystemConfig(), ExosystemConfig.sine(0.05, 0.5, 0.01)])
@pytest.mark.parametrize("gamma", [0.9, 0.99, 0.999])
def test_closed_form_lqr_equals_drake_dare(exosystem, gamma):
    Wd, Ud = exosystem.Wd_matrix, exosystem.Ud_matrix
    Sbar, R = augmented_weights(1.0, 0.2, Ud)
    for Ce in (0.011, 0.05, 0.11, 0.21, 2.0):
        for Ke in (0.4, 1.2):
            Ae, Be = 1.0 - 0.01 * Ke / Ce, -0.01 / Ce
            A, B = augmented_system(Ae, Be, Wd)
            L_ref, P_ref = discounted_lqr_gain(A, B, Sbar, R, gamma)
            L, P = exogenous_lqr_gain(Ae, Be, Wd, Ud, 1.0, 0.2, gamma)
            scale = max(1.0, np.abs(P_ref).max())
            np.testing.assert_allclose(L, L_ref, rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(P, P_ref, rtol=0, atol=1e-10 * scale)


def test_closed_form_lqr_refuses_what_it_cannot_solve():
    with pytest.raises(ValueError, match="gamma"):
        exogenous_lqr_gain(0.9, -0.1, np.eye(1), np.eye(1), 1.0, 0.2, 1.0)
    with pytest.raises(ValueError, match="closed form"):
        exogenous_lqr_gain(1.5, -0.1, np.eye(1), np.eye(1), 0.0, 0.2, 0.99)
