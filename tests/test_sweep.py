"""Sweeps: a 4-run sweep gives identical rows in this process, on the local pool and on Dask."""
import csv

import pytest

from diagrams.studies.sweep import SweepSpec, expand, identity_columns, run_sweep, summary_plot, write_csv

SWEEP = SweepSpec(mass_error=(0.0, 0.4), seeds=(0, 1), duration=1.5, mode="full")


def test_expand_grid_and_random():
    runs = expand(SWEEP)
    assert len(runs) == 4 and [r["index"] for r in runs] == [0, 1, 2, 3]
    assert {(r["mass_error"], r["seed"]) for r in runs} == {(0.0, 0), (0.0, 1), (0.4, 0), (0.4, 1)}
    random = expand(SweepSpec(kind="random", n_random=5, mass_error=(0.0, 0.5), profile=("sinusoid", "step"),
                              seeds=(0, 1, 2)))
    assert len(random) == 5 and all(0.0 <= r["mass_error"] <= 0.5 for r in random)
    assert random == expand(SweepSpec(kind="random", n_random=5, mass_error=(0.0, 0.5),
                                      profile=("sinusoid", "step"), seeds=(0, 1, 2)))    # seeded
    with pytest.raises(ValueError, match="profile"):
        SweepSpec(profile=("wavy",))


def test_local_pool_and_dask_give_identical_rows(tmp_path):
    runs = expand(SWEEP)
    serial, _ = run_sweep(runs, workers=1)
    assert all(row["status"] == "ok" for row in serial), [row["error"] for row in serial]
    pool, _ = run_sweep(runs, workers=2)
    assert [identity_columns(r) for r in pool] == [identity_columns(r) for r in serial]
    # runs differ from each other (the parameters reach the diagram)
    assert len({(row["gain_rel_error_median_x"], row["final_error_dob_rad"]) for row in serial}) == 4
    assert len({row["final_error_dob_rad"] for row in serial}) == 4
    write_csv(pool, tmp_path / "sweep.csv")
    with open(tmp_path / "sweep.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 4 and float(rows[3]["mass_error"]) == 0.4
    summary_plot(pool, tmp_path / "sweep_summary.png")
    assert (tmp_path / "sweep_summary.png").stat().st_size > 0

    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        rows_dask, _ = run_sweep(runs, dask_address=cluster.scheduler_address)
    assert [identity_columns(r) for r in rows_dask] == [identity_columns(r) for r in serial]
