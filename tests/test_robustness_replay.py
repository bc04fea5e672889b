"""A Monte-Carlo row whose certified run and paper-DOB baseline replay one recording of the scenario's
Cartesian side (diagrams.studies.robustness.certified_recording) equals the row of live runs."""
import math

import pytest

import diagrams.studies.robustness as robustness
from diagrams.studies.robustness import MonteCarloSettings, monte_carlo_run

# replayed joint logs equal the live ones to 1e-9 x (1 + max |signal|) (tests/test_replay.py,
# 1000x below the integrator's accuracy 1e-6; measured: identical); the row's numbers are metrics of
# those logs and of the same calibration: 1e-9 relative
ROW_TOLERANCE = 1e-9
NOT_COMPARED = ("wall_s", "message", "paper_dob_message", "paper_learner_message")   # timings, labelled texts


def _assert_rows_equal(live: dict, replayed: dict) -> None:
    assert set(live) == set(replayed)
    for key, value in live.items():
        if key in NOT_COMPARED:
            continue
        other = replayed[key]
        if isinstance(value, float) and not isinstance(value, bool) and math.isfinite(value):
            assert other == pytest.approx(value, rel=ROW_TOLERANCE, abs=ROW_TOLERANCE), key
        else:
            assert other == value, key


@pytest.mark.parametrize("seed", [3])
def test_a_monte_carlo_row_on_one_recording_equals_the_live_row(seed, monkeypatch):
    settings = MonteCarloSettings(duration=6.0)
    replayed = monte_carlo_run(seed, settings)
    calls = []

    def live(config):      # no recording: every run simulates its Cartesian side (the code before the change)
        calls.append(config)
        return None

    monkeypatch.setattr(robustness, "certified_recording", live)
    live_row = monte_carlo_run(seed, settings)
    assert len(calls) == 1 and live_row["status"] == "ok" and live_row["dob_max_error"] is not None
    _assert_rows_equal(live_row, replayed)
