"""scripts/benchmark.py --quick runs end to end and writes benchmark.json with the documented keys."""
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_benchmark_quick_writes_documented_keys(tmp_path):
    completed = subprocess.run([sys.executable, str(ROOT / "scripts" / "benchmark.py"), "--quick", "--duration", "0.5",
                                "--mc-runs", "1", "--mc-duration", "5.5", "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert completed.returncode == 0, completed.stderr[-3000:]
    data = json.loads((tmp_path / "benchmark.json").read_text())
    for key in ("full", "cartesian", "floor", "dob_only"):
        row = data[key]
        assert set(row["wall_s"]) >= {"median", "min", "max"}
        assert row["wall_s"]["min"] <= row["wall_s"]["median"] <= row["wall_s"]["max"]
        assert row["simulated_s"] == 0.5 and row["real_time_factor"] > 0
    assert data["full_over_floor"] > 0
    assert data["full_over_trajectory_floor"] > 0 and data["dob_only_over_trajectory_floor"] > 0
    # the trajectory floor follows the live run: its integrator does the live run's work (the PD
    # floor around q(0) does not), so the ratio against it compares Python overhead only
    live = data["full"]["integrator"]["steps"]
    assert abs(data["floor_trajectory"]["integrator"]["steps"] - live) <= 0.05 * live
    assert data["floor"]["integrator"]["steps"] < 0.8 * live
    for name in ("qlearning_block", "lqr_block", "dob_update", "ik_reference", "environment"):
        assert data["blocks_us_per_call"][name] >= 0
    assert data["lmi_design_s"] > 0 and data["peak_rss_mb"] > 0
    assert "| full |" in completed.stdout
    # the Monte-Carlo row (scripts/robustness.py as a subprocess) in the same run
    mc = data["monte_carlo"]
    assert mc["runs"] == 1 and mc["duration_s"] == 5.5 and mc["workers"] == 2 and mc["wall_s"] > 0
    assert "monte_carlo: 1 runs" in completed.stdout
