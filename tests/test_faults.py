"""Faults and hard cases (diagrams/studies/robustness.py): each ends with a valid result or a documented
error naming time / block / signal; none crashes or hangs (every run has a wall-time budget)."""
import dataclasses

import numpy as np
import pytest

from diagrams.config import ScenarioConfig
from diagrams.studies.robustness import DOCUMENTED_ERRORS, FAULT_SCENARIOS, fault_scenario, run_guarded
from diagrams.errors import SimulationDiverged
from diagrams.run.monitor import simulate
from diagrams.run.simulate import _require_finite_result, run_cartesian
from systems.impedance import LearnerDivergedError

BASE = ScenarioConfig(duration=10.0, max_wall_s=120.0)


@pytest.fixture(scope="module")
def outcomes():
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = run_guarded(fault_scenario(name, BASE), name, keep_result=True)
        return cache[name]
    return get


def _valid(outcome):
    assert outcome.ok, f"{outcome.name}: {outcome.error}: {outcome.message}"
    result = outcome.result
    for log in result.loops.values():
        assert np.all(np.isfinite(log.q)) and np.all(np.isfinite(log.torque))
    assert np.all(np.isfinite(result.cartesian.learned.gain))
    return result


@pytest.mark.parametrize("name", sorted(FAULT_SCENARIOS))
def test_every_fault_scenario_ends_valid_or_with_a_documented_error(outcomes, name):
    outcome = outcomes(name)              # run_guarded re-raises anything that is not documented
    if outcome.ok:
        _valid(outcome)
    else:
        assert outcome.error in {error.__name__ for error in DOCUMENTED_ERRORS}
        assert outcome.message


def test_force_noise_and_dropouts_keep_the_certified_bound(outcomes):
    outcome = outcomes("force_noise_dropout")
    _valid(outcome)
    assert outcome.metrics["inside_certified_bound"] is True


@pytest.mark.parametrize("name", ["step_Ke", "step_Ce"])
def test_step_change_learner_reconverges_within_5_percent(outcomes, name):
    outcome = outcomes(name)
    _valid(outcome)
    m = outcome.metrics
    assert m["gain_error_before_step"] < 0.05
    assert m["gain_error_peak_after_step"] > 0.05          # the step does change the optimal gain
    assert m["reconverged"], m
    assert m["gain_error_max_after_reconvergence"] < 0.05
    assert m["reconvergence_time_s"] < 3.0                  # measured 0.86 s for both
    assert m["inside_certified_bound"] is True


def test_ten_times_faster_environment(outcomes):
    outcome = outcomes("fast_environment")
    _valid(outcome)
    assert outcome.metrics["gain_rel_error_median"] < 0.05


def test_long_saturation_is_a_valid_uncertified_run(outcomes):
    outcome = outcomes("saturation")
    result = _valid(outcome)
    assert outcome.metrics["saturation_fraction_dob"] > 0.1
    active = np.any(result.loops["dob"].saturation > 0.5, axis=1).astype(int)
    longest = max(len(run) for run in "".join(map(str, active)).split("0"))
    assert longest >= 50                                    # >= 0.5 s in one stretch
    assert result.calibration["source"] == "config"
    assert result.calibration["certified_run_within_design"] is False   # the certificate does not apply
    # and it is reported so: no certified bound, not "inside"; the design's bound is kept apart
    assert result.metrics["certified"] is False and result.metrics["certified_bound"] is None
    assert result.metrics["dob_inside_certified_bound_after_5s"] is False
    assert result.metrics["uncertified_design_bound"] == result.design.bound


def test_saturation_calibrated_backs_off_to_a_certified_design(outcomes):
    outcome = outcomes("saturation_calibrated")
    _valid(outcome)
    iterations = {it["run"]: it for it in outcome.result.calibration["iterations"]}
    requested, backoff, run = iterations["pd_calibration"], iterations["backoff_0"], iterations["dob_calibration_0"]
    assert backoff["infeasible_wbar"] == requested["wbar_design"] > backoff["wbar_design"]
    # the DOB calibration run (other episode) measures inside the backed-off bounds, and the run is certified
    assert run["wbar_measured"] <= backoff["wbar_design"] and run["dbar_measured"] <= backoff["dbar_design"]
    assert outcome.result.metrics["certified"] is True, outcome.result.metrics.get("certificate_reasons")
    assert outcome.metrics["inside_certified_bound"] is True


def test_saturation_uncertifiable_is_the_documented_lmi_error(outcomes):
    outcome = outcomes("saturation_uncertifiable")
    assert outcome.error == "LmiInfeasibleError"
    assert "tau_max" in outcome.message and "wbar" in outcome.message


def test_payload_mid_run(outcomes):
    outcome = outcomes("payload")
    _valid(outcome)
    assert outcome.metrics["inside_certified_bound"] is True


def test_exploration_off_learner_does_not_blow_up():
    # longer than max_rejections = 2000 samples: unexcited refusals hold the gain, they are no divergence
    config = fault_scenario("exploration_off", dataclasses.replace(BASE, duration=30.0))
    result = run_cartesian(config)
    gain = result.learned.gain
    assert np.all(np.isfinite(gain)) and np.allclose(gain, gain[0])       # keeps L0, never a bad gain
    assert np.max(np.abs(result.learned.position)) < 0.1
    assert np.all(np.isfinite(result.learned.force))


def test_paper_learner_reports_cleanly(outcomes):
    """The full run stops at the first symptom of the learner's divergence: the learner itself, the
    reference leaving the workspace, or (in the PD calibration of the other episode) an arm driven
    beyond max_joint_speed by that reference -- named with its run and block."""
    outcome = outcomes("paper_learner")
    assert outcome.error in ("LearnerDivergedError", "UnreachableError", "SimulationDiverged")
    assert "at t = " in outcome.message
    if outcome.error == "SimulationDiverged":
        assert "calibration (PD, other episode)" in outcome.message and "joint speed" in outcome.message
    with pytest.raises(LearnerDivergedError, match=r"QLearningImpedance axis \d at t = .* s: "):
        run_cartesian(fault_scenario("paper_learner", BASE))


def test_paper_dob_preset_reports_cleanly(outcomes):
    outcome = outcomes("paper_dob")
    assert outcome.error == "SimulationDiverged"
    assert "plant_dob" in outcome.message and "t = " in outcome.message and "joint speed" in outcome.message


def test_wall_time_budget_stops_a_run():
    with pytest.raises(SimulationDiverged, match=r"wall-time budget max_wall_s = 0\.3 s exceeded"):
        run_cartesian(dataclasses.replace(BASE, duration=200.0, max_wall_s=0.3))


def test_non_finite_state_stops_with_block_and_time():
    from pydrake.systems.primitives import LinearSystem

    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    # discrete x(k+1) = 1e100 x(k): overflows to inf after a few samples
    builder.AddNamedSystem("exploding", LinearSystem(np.array([[1e100]]), np.zeros((1, 0)), np.eye(1),
                                                     np.zeros((1, 0)), 0.01))
    system = builder.Build()

    def setup(context):
        context.SetDiscreteState([1.0])
    with pytest.raises(SimulationDiverged, match=r"non-finite state at t = .* in block 'exploding'") as info:
        simulate(system, 1.0, context_setup=setup)
    assert info.value.block == "exploding" and info.value.time is not None


def test_results_with_nan_are_refused():
    result = run_cartesian(dataclasses.replace(BASE, duration=0.5))
    position = result.learned.position.copy()
    position[3, 1] = np.nan
    result.learned.position = position
    with pytest.raises(SimulationDiverged, match=r"non-finite position of 'environment_learned' at t = 0\.03"):
        _require_finite_result(result)
