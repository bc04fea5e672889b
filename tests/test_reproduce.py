"""The main entry point end to end (short run): every file it promises, with the promised content."""
import csv
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    subprocess.run([sys.executable, str(ROOT / "scripts" / "reproduce_paper.py"), "--out", str(out),
                    "--duration", "7", "--meshcat", "--quiet"], check=True, cwd=ROOT, timeout=600)
    return out


def test_every_figure_and_file_is_written(out):
    for name in ("fig3_impedance_gain.png", "fig4_interaction_force.png", "fig5_cost_to_go.png", "gain_error.png",
                 "fig6_joint_positions.png", "fig7_joint_errors.png", "diagram.svg", "diagram_controller.svg",
                 "cartesian.csv", "joint.csv", "dob_design.json", "metrics.json", "animation.html"):
        path = out / name
        assert path.exists() and path.stat().st_size > 1000, name
    png = (out / "fig6_joint_positions.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert "<svg" in (out / "diagram.svg").read_text()[:2000]


def test_animation_is_self_contained(out):
    html = (out / "animation.html").read_text()
    assert not re.search(r"<script[^>]+src=[\"']https?:", html)
    assert "meshcat" in html.lower()


def test_joint_csv_and_design_json(out):
    with open(out / "joint.csv") as handle:
        header = next(csv.reader(handle))
    assert header == ["t", "q1", "q2", "qr1", "qr2", "e1", "e2", "tau1", "tau2", "Fhat1", "Fhat2", "Fhat3", "Fhat4",
                      "sat1", "sat2", "e1_nodob", "e2_nodob", "e1_pd", "e2_pd"]
    rows = np.loadtxt(out / "joint.csv", delimiter=",", skiprows=1)
    assert rows.shape[0] == 701 and np.all(np.isfinite(rows))
    np.testing.assert_allclose(rows[:, 5], rows[:, 1] - rows[:, 3], atol=1e-9)   # e1 = q1 - qr1
    design = json.loads((out / "dob_design.json").read_text())
    for key in ("Phi", "Gamma", "Wf", "Uf", "K1", "K2", "K3", "V1", "V2", "P1", "P2", "lam", "mu_w", "mu_d",
                "wbar", "dbar", "tau_max", "Cz", "bound"):
        assert key in design, key
    # re-check the certificate from the JSON alone: every unsaturated/saturated vertex closed loop is Schur
    Phi, Gamma = np.array(design["Phi"]), np.array(design["Gamma"])
    K1, V1 = np.array(design["K1"]), np.array(design["V1"])
    for d1 in (0, 1):
        for d2 in (0, 1):
            D = np.diag([d1, d2])
            A = Phi + Gamma @ (D @ K1 + (np.eye(2) - D) @ V1)
            assert np.max(np.abs(np.linalg.eigvals(A))) < 1
    P1 = np.array(design["P1"])
    assert np.all(np.linalg.eigvalsh(0.5 * (P1 + P1.T)) > 0)


def test_metrics_sections(out):
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["config"]["T"] == 0.01 and metrics["config"]["gamma"] == 0.99
    joint = metrics["joint"]
    for key in ("rms_error_after_5s", "max_error_after_5s"):
        assert set(joint[key]) == {"dob", "no_dob", "pd"}
    assert joint["certified_bound"] > 0 and 0 <= joint["saturation_fraction"]["dob"] <= 1
    lmi = metrics["lmi"]
    for key in ("status", "lam", "bound", "solve_time_s", "solver", "max_vertex_spectral_radius", "max_lmi_eigenvalue"):
        assert key in lmi, key
    assert lmi["solver"] == "clarabel" and lmi["max_vertex_spectral_radius"] < 1 and lmi["max_lmi_eigenvalue"] < 0
    assert joint["certified"] is True and lmi["applies_to_run"] is True


def _reproduce(tmp_path, config: dict, duration: float):
    config_file = tmp_path / "config.json"
    config_file.write_text(json.dumps(config))
    out = tmp_path / "out"
    process = subprocess.run([sys.executable, str(ROOT / "scripts" / "reproduce_paper.py"), "--out", str(out),
                              "--duration", str(duration), "--config", str(config_file), "--quiet"],
                             cwd=ROOT, timeout=600, capture_output=True, text=True)
    return process, out


def test_paper_dob_preset_short_run_is_reported_uncertified(tmp_path):
    # 0.4 s: before the printed gains throw the arm (0.61 s); no LMI, nothing certified
    process, out = _reproduce(tmp_path, {"dob": {"preset": "paper"}}, 0.4)
    assert process.returncode == 0, process.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["lmi"]["status"].startswith("none") and metrics["lmi"]["model_closed_loop_spectral_radius"] > 1
    assert metrics["joint"]["certified"] is False and metrics["joint"]["certified_bound"] is None
    design = json.loads((out / "dob_design.json").read_text())
    assert design["certified"] is False and np.array(design["K1"]).shape == (2, 4)
    assert (out / "fig7_joint_errors.png").stat().st_size > 0


def test_documented_stop_exits_cleanly_with_provenance(tmp_path):
    # the paper preset over 2 s: the arm is thrown at t = 0.61 s (SimulationDiverged)
    process, out = _reproduce(tmp_path, {"dob": {"preset": "paper"}}, 2.0)
    assert process.returncode == 2
    assert "Traceback" not in process.stderr
    assert re.search(r"stopped with SimulationDiverged: .* at t = 0\.6\d+ s in block 'plant_dob'", process.stderr)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["error"]["type"] == "SimulationDiverged" and metrics["config"]["dob"]["preset"] == "paper"
    assert not (out / "fig7_joint_errors.png").exists()


def test_readme_commands_and_ci_agree():
    lines = (ROOT / "README.md").read_text().splitlines()
    head = "\n".join(lines[:5])
    assert "python scripts/reproduce_paper.py" in head and "python -m pytest" in head
    ci = (ROOT / ".ci" / "run").read_text()
    command = re.search(r"TEST_COMMAND='([^']+)'", ci).group(1)
    assert command in head


def test_readme_snippet_runs():
    readme = (ROOT / "README.md").read_text()
    code = re.search(r"```python\n(.*?)```", readme, re.S).group(1).replace("AdvanceTo(120.0)", "AdvanceTo(2.0)")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, timeout=120)
