"""Tiny Monte-Carlo through the script (the >= 100-run evidence is in docs/robustness.md)."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from diagrams.studies.robustness import sample_scenario, summarise

ROOT = Path(__file__).resolve().parents[1]


def test_sampled_scenarios_are_seeded_and_within_ranges():
    a, pa = sample_scenario(7)
    b, pb = sample_scenario(7)
    assert a == b and pa == pb
    for seed in range(20):
        _, p = sample_scenario(seed)
        for key in ("mass_scale_1", "mass_scale_2", "inertia_scale_1", "inertia_scale_2"):
            assert 0.7 <= p[key] <= 1.3


def test_script_writes_csv_and_json(tmp_path):
    out = tmp_path / "mc"
    subprocess.run([sys.executable, str(ROOT / "scripts" / "robustness.py"), "--out", str(out), "--runs", "2",
                    "--seed", "3", "--duration", "6", "--quiet"], check=True, cwd=ROOT, timeout=300)
    rows = (out / "robustness.csv").read_text().strip().splitlines()
    assert len(rows) == 3
    data = json.loads((out / "robustness.json").read_text())
    for name in ("dob", "no_dob", "pd", "paper_dob", "paper_learner"):
        entry = data[name]
        assert entry["runs"] == 2
        for key in ("bounded_fraction", "inside_bound_fraction", "gain_rel_error_median"):
            assert key in entry
    assert data["dob"]["bounded_fraction"] == 1.0
    assert data["paper_dob"]["bounded_fraction"] == 0.0
    assert (out / "robustness.png").exists()


def test_summary_counts_statuses():
    rows = [{"dob_bounded": True, "dob_inside_bound": True, "dob_status": "ok", "dob_gain_rel_error": 0.01,
             "dob_max_error": 1e-3},
            {"dob_bounded": False, "dob_inside_bound": False, "dob_status": "LmiInfeasibleError",
             "dob_gain_rel_error": None, "dob_max_error": None}]
    s = summarise(rows, ("dob",))["dob"]
    assert s["runs"] == 2 and s["bounded_fraction"] == 0.5 and s["statuses"] == {"ok": 1, "LmiInfeasibleError": 1}
    assert s["gain_rel_error_median"] == pytest.approx(0.01)
