"""The Cartesian diagram on the paper's environment: learned gain vs LQR, reference steps, costs."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from diagrams.config import EnvironmentConfig, ScenarioConfig
from diagrams.results.metrics import stage_costs
from diagrams.run.simulate import run_cartesian
from systems.qlearning import ExplorationConfig

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_paper_environment_two_periods_meets_both_targets(seed):
    """Default method and exploration, 2 periods of eq. (69), in the real diagram (issue targets)."""
    result = run_cartesian(ScenarioConfig(exploration=ExplorationConfig(seed=seed)))
    assert len(result.t) >= 2 * 12566
    for axis in ("x", "y"):
        m = result.metrics[axis]
        assert m["evaluation_window_samples"] == [12566, 2 * 12566]
        assert m["gain_rel_error_median"] <= 0.005, m
        assert m["gain_rel_error_max"] <= 0.05, m
        assert m["cost_ratio_vs_lqr"] <= 1.05, m
        assert m["max_reference_step_m"] <= 0.006, m
    # independent recomputation of the metrics from the raw logs
    L, L_star = result.learned.gain, result.lqr.gain
    error = np.linalg.norm(L - L_star, axis=2) / np.linalg.norm(L_star, axis=2)
    window = error[12566:2 * 12566]
    np.testing.assert_allclose(np.median(window, axis=0),
                               [result.metrics[a]["gain_rel_error_median"] for a in ("x", "y")], rtol=1e-12)
    steps = np.abs(np.diff(result.learned.position, axis=0))[100:]
    np.testing.assert_allclose(steps.max(axis=0), [result.metrics[a]["max_reference_step_m"] for a in ("x", "y")])


def test_frozen_environment_in_diagram_converges_to_lqr():
    config = ScenarioConfig(duration=30.0, environment=EnvironmentConfig(kind="constant", Ce_offset=0.11))
    result = run_cartesian(config)
    error = np.linalg.norm(result.learned.gain - result.lqr.gain, axis=2) / np.linalg.norm(result.lqr.gain, axis=2)
    assert np.all(error[300:] < 0.01)
    assert np.all(error[-1] < 1e-4)
    # every sample of the LQR twin uses the same constant gain
    assert np.ptp(result.lqr.gain[:, 0, 0]) < 1e-12


def test_stage_cost_matches_definition():
    result = run_cartesian(ScenarioConfig(duration=2.0))
    cost = stage_costs(result.learned, result.sigma, 1.0, 0.2, np.array([[1.0]]))
    x, sigma, fe = result.learned.position, result.sigma[:, :, 0], result.learned.force
    np.testing.assert_allclose(cost, (x - sigma) ** 2 + 0.2 * fe ** 2, rtol=1e-12, atol=1e-18)


def test_reproduce_script_cartesian_part_writes_everything(tmp_path):
    """``--part cartesian`` writes what its help says, alone: Figs. 3-5, gain_error.png, cartesian.csv and
    metrics.json; no diagram picture, so no Graphviz note either (run on a PATH without Graphviz)."""
    config = tmp_path / "config.json"
    config.write_text(json.dumps({"environment": {"Ke": 0.5, "Ce_offset": 0.12, "Ce_amplitude": 0.1,
                                                  "Ce_rate": 0.001}, "learner": {"gamma": 0.98}}))
    out = tmp_path / "out"
    python_only = str(Path(sys.executable).parent)      # PATH holding the interpreter's directory only
    assert not (Path(python_only) / "dot").exists()
    done = subprocess.run([sys.executable, str(ROOT / "scripts" / "reproduce_paper.py"), "--out", str(out),
                           "--duration", "3", "--seed", "4", "--part", "cartesian", "--config", str(config), "--quiet"],
                          check=True, cwd=ROOT, timeout=300, capture_output=True, text=True,
                          env={**os.environ, "PATH": python_only, "MPLBACKEND": "Agg"})
    assert done.stderr == ""
    files = ("fig3_impedance_gain.png", "fig4_interaction_force.png", "fig5_cost_to_go.png", "gain_error.png",
             "cartesian.csv", "metrics.json")
    assert sorted(path.name for path in out.iterdir()) == sorted(files)
    for name in files:
        assert (out / name).stat().st_size > 1000, name
    metrics = json.loads((out / "metrics.json").read_text())
    assert "diagram_picture" not in metrics
    assert metrics["config"]["gamma"] == 0.98 and metrics["config"]["T"] == 0.01
    assert metrics["config"]["environment"]["Ke"] == 0.5
    assert metrics["config"]["exploration"]["seed"] == 4
    header = (out / "cartesian.csv").read_text().splitlines()[0].split(",")
    assert header == ["t", "Ce_x", "Ke_x", "Ce_y", "Ke_y", "x_x", "x_y", "sigma_x", "sigma_y", "fe_x", "fe_y",
                      "L1_x", "L2_x", "L1_y", "L2_y", "L1_lqr_x", "L2_lqr_x", "L1_lqr_y", "L2_lqr_y",
                      "cost_to_go_x", "cost_to_go_y"]
    rows = np.loadtxt(out / "cartesian.csv", delimiter=",", skiprows=1)
    assert rows.shape == (301, 21)
    k = np.arange(301)
    np.testing.assert_allclose(rows[:, 1], 0.12 + 0.1 * np.sin(0.001 * k), rtol=1e-9)
    for axis in ("x", "y"):
        for key in ("gain_rel_error_median", "gain_rel_error_max", "steps_to_1pct", "cost_ratio_vs_lqr",
                    "max_reference_step_m"):
            assert key in metrics["cartesian"][axis]


def test_config_json_unknown_key_is_rejected(tmp_path):
    from diagrams.config import config_from_dict

    with pytest.raises(ValueError, match="learner.gama"):
        config_from_dict(ScenarioConfig, {"learner": {"gama": 0.9}})
    with pytest.raises(ValueError, match="gamma"):
        config_from_dict(ScenarioConfig, {"learner": {"gamma": 1.0}})
