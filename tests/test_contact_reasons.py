"""The reasons a contact run gives when (c) fails, for both certificate forms: the run's bounds are numbers
(2-norms) or lists (per joint). Regression: with the per-joint certificate (``dob.bound_form`` "auto" on the
Panda) the 251.4 s Panda contact run ended in ``TypeError: unsupported format string passed to
list.__format__`` instead of its reasons."""
from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from diagrams.config import ScenarioConfig
from diagrams.run.contact_run import _calibration_coverage, _covering_design
from systems.lmi import LmiInfeasibleError

PER_JOINT = {"wbar_after_entry": [0.5, 2.0, 0.25], "dbar_after_entry": [0.1, 0.2, 0.05], "unmatched_F_max": 3e-5,
             "unmatched_F_max_after_entry": 2e-5, "reference_unmatched_max_after_entry": 3e-4}
SCALAR = {"wbar_after_entry": 2.1, "dbar_after_entry": 0.23, "unmatched_F_max": 3e-5}


class _Target:
    """A calibration target whose design records its inputs and is infeasible (or returns a bound)."""

    def __init__(self, feasible: bool):
        self.feasible, self.calls = feasible, []

    def design(self, wbar, dbar, ebar, rbar=0.0):
        self.calls.append((wbar, dbar, ebar, rbar))
        if not self.feasible:
            raise LmiInfeasibleError("infeasible")
        return SimpleNamespace(bound=0.0123)


@pytest.mark.parametrize("record", [PER_JOINT, SCALAR], ids=["per_joint", "scalar"])
def test_the_coverage_reason_names_both_runs_bounds_in_their_form(record):
    base = ScenarioConfig()
    config = dataclasses.replace(base, dob=dataclasses.replace(base.dob, calibration_duration=125.7))   # as calibrated
    calibration = {"iterations": [{"run": "dob_calibration_0", "wbar_measured": record["wbar_after_entry"],
                                   "dbar_measured": record["dbar_after_entry"]}]}
    reason = _calibration_coverage(calibration, config, record)
    assert reason.startswith("(c) the calibration episode covered")
    expected = "[0.5, 2, 0.25]" if isinstance(record["wbar_after_entry"], list) else "2.1"
    assert f"the certified run reached {expected}" in reason


@pytest.mark.parametrize("feasible", [True, False])
def test_the_covering_design_takes_the_runs_per_joint_bounds_times_the_margin(feasible):
    config, target = ScenarioConfig(), _Target(feasible)
    reason = _covering_design(target, PER_JOINT, config)
    (wbar, dbar, ebar, rbar), = target.calls
    margin = config.dob.margin
    np.testing.assert_allclose(wbar, margin * np.array(PER_JOINT["wbar_after_entry"]), rtol=1e-15)
    np.testing.assert_allclose(dbar, margin * np.array(PER_JOINT["dbar_after_entry"]), rtol=1e-15)
    assert ebar == pytest.approx(margin * 2e-5, rel=1e-15) and rbar == pytest.approx(margin * 3e-4, rel=1e-15)
    assert ("feasible" in reason and "0.0123" in reason) if feasible else "infeasible" in reason


def test_the_covering_design_of_a_scalar_run_passes_numbers():
    target = _Target(True)
    _covering_design(target, SCALAR, ScenarioConfig())
    wbar, dbar, ebar, rbar = target.calls[0]
    assert isinstance(wbar, float) and isinstance(dbar, float) and rbar == 0.0
