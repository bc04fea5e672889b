"""The ``controller_tick_us`` row of scripts/benchmark.py (diagrams/studies/benchmark.py): the LCM
controller's cost per 10 ms tick."""
from __future__ import annotations

from diagrams.studies.benchmark import controller_tick
from tests.robots import needs_panda


@needs_panda
def test_controller_tick_row_counts_every_tick_and_fits_the_period():
    row = controller_tick(0.3)
    assert row["ticks"] == 31 and row["period_us"] == 10000.0   # ticks k = 0..30 at T = 10 ms
    assert 0 < row["median_us"] <= row["p99_us"] <= row["max_us"]
    assert 0 < row["cpu_median_us"] <= row["cpu_max_us"]
    # CPU time of this process, insensitive to the other jobs on the machine: ~2.7 ms measured on
    # the 20 s run; a controller that needs the whole period cannot run on a robot
    assert row["cpu_median_us"] < row["period_us"]
