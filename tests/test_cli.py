"""Every configuration or command-line mistake of the main entry point: exit 2, exactly one stderr line
``error: ...`` naming the field or file, no traceback, nothing written. Validation happens before any
simulation, so each case takes only the start-up time of the script."""
from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from diagrams.config import ConfigError, ScenarioConfig, config_from_dict

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "reproduce_paper.py"


def _run(tmp_path: Path, *args: str, debug: bool = False) -> subprocess.CompletedProcess:
    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.run([sys.executable, str(SCRIPT), *args, "--quiet", *(["--debug"] if debug else [])],
                          cwd=tmp_path, capture_output=True, text=True, timeout=120, env=env)


def _config(tmp_path: Path, text: str) -> str:
    (tmp_path / "config.json").write_text(text)
    return "config.json"


def _assert_refused(process: subprocess.CompletedProcess, *expected: str) -> str:
    lines = process.stderr.splitlines()
    assert process.returncode == 2, process.stderr
    assert "Traceback" not in process.stderr
    assert len(lines) == 1 and lines[0].startswith("error: "), process.stderr
    for text in expected:
        assert text in lines[0], (text, lines[0])
    assert process.stdout == ""
    return lines[0]


def _files(path: Path) -> set[str]:
    return {str(p.relative_to(path)) for p in path.rglob("*")}


def test_typo_key_suggests_the_closest_field(tmp_path):
    name = _config(tmp_path, json.dumps({"environment": {"Kee": 0.4}}))
    line = _assert_refused(_run(tmp_path, "--config", name, "--out", "out"), "config.json", "environment.Kee",
                           "did you mean 'environment.Ke'")
    assert line.startswith("error: config.json: ")
    assert not (tmp_path / "out").exists()


def test_quoted_number_is_refused(tmp_path):
    name = _config(tmp_path, json.dumps({"environment": {"Ke": "0.4"}}))
    line = _assert_refused(_run(tmp_path, "--config", name, "--out", "out"))
    assert line == 'error: config.json: environment.Ke: expected a number, got the string "0.4"'
    assert not (tmp_path / "out").exists()


def test_boolean_is_not_a_number(tmp_path):
    name = _config(tmp_path, json.dumps({"learner": {"gamma": True}}))
    line = _assert_refused(_run(tmp_path, "--config", name, "--out", "out"))
    assert line == "error: config.json: learner.gamma: expected a number, got the boolean true"
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("value, shown", [("-5", "-5"), ("abc", "'abc'"), ("0", "0"), ("nan", "nan")])
def test_bad_duration_is_refused(tmp_path, value, shown):
    line = _assert_refused(_run(tmp_path, "--duration", value, "--out", "out"))
    assert line == f"error: --duration: expected a positive number, got {shown}"
    assert not (tmp_path / "out").exists()


def test_bad_json_names_file_line_and_column(tmp_path):
    name = _config(tmp_path, '{\n  "environment": {"Ke": 0.4,}\n}\n')
    line = _assert_refused(_run(tmp_path, "--config", name, "--out", "out"))
    assert line.startswith("error: config.json: line 2, column 29: invalid JSON")
    assert not (tmp_path / "out").exists()


def test_missing_config_file(tmp_path):
    line = _assert_refused(_run(tmp_path, "--config", "nowhere.json", "--out", "out"))
    assert line == "error: nowhere.json: no such file"
    assert not (tmp_path / "out").exists()


def test_out_under_a_file(tmp_path):
    (tmp_path / "results").write_text("not a directory")
    before = _files(tmp_path)
    line = _assert_refused(_run(tmp_path, "--out", "results/run1"), "--out", "results")
    assert "which is a file" in line
    assert _files(tmp_path) == before and (tmp_path / "results").read_text() == "not a directory"


def test_value_error_of_a_block_names_the_field(tmp_path):
    name = _config(tmp_path, json.dumps({"learner": {"gamma": 1.5}}))
    _assert_refused(_run(tmp_path, "--config", name, "--out", "out"), "config.json: learner.gamma", "(0, 1)", "1.5")
    assert not (tmp_path / "out").exists()


def test_unknown_robot_says_how_to_load_any_other_arm(tmp_path):
    line = _assert_refused(_run(tmp_path, "--robot", "ur5", "--out", "out"))
    assert line == ("error: --robot: expected one of 'two_link', 'panda', got 'ur5'; any other arm: leave out --robot "
                    'and give --config FILE, a scenario file with robot.preset "file", robot.path (its URDF or SDF '
                    "file) and robot.end_effector_frame (docs/robots.md)")
    assert not (tmp_path / "out").exists()
    # what the line names is what the loader takes: that section is a valid scenario (the file is read later)
    config = config_from_dict(ScenarioConfig, {"robot": {"preset": "file", "path": "ur5.urdf",
                                                         "end_effector_frame": "tool0"}})
    assert (config.robot.preset, config.robot.path, config.robot.end_effector_frame) == ("file", "ur5.urdf", "tool0")


def test_debug_shows_the_traceback(tmp_path):
    name = _config(tmp_path, json.dumps({"environment": {"Ke": "0.4"}}))
    process = _run(tmp_path, "--config", name, "--out", "out", debug=True)
    assert process.returncode == 2 and "Traceback" in process.stderr and "ConfigError" in process.stderr
    assert not (tmp_path / "out").exists()


# the loader itself (no subprocess): the type rules behind the messages
@pytest.mark.parametrize("data, field, detail", [
    ({"exploration": {"seed": 1.5}}, "exploration.seed", "expected an integer, got 1.5"),
    ({"exploration": {"seed": False}}, "exploration.seed", "expected an integer, got the boolean false"),
    ({"arm": {"gravity": [0.0, -9.81]}}, "arm.gravity", "expected a list of 3 numbers, got a list of 2 items"),
    ({"arm": {"masses": [1.0, "1.3"]}}, "arm.masses[1]", 'expected a number, got the string "1.3"'),
    ({"exosystem": {"Wd": [1.0]}}, "exosystem.Wd[0]", "expected a list of numbers, got 1.0"),
    ({"environment": [0.4]}, "environment", "expected an object, got a list of 1 item"),
    ({"dob": {"wbar": "1"}}, "dob.wbar", 'expected a number or a list of numbers or null, got the string "1"'),
    ({"dob": {"wbar": [1.0, "1"]}}, "dob.wbar[1]", 'expected a number, got the string "1"'),
    ({"duration": "5"}, "duration", 'expected a number, got the string "5"'),
])
def test_loader_type_rules(data, field, detail):
    with pytest.raises(ConfigError) as caught:
        config_from_dict(ScenarioConfig, data, source="c.json")
    assert caught.value.field == field and caught.value.detail == detail
    assert str(caught.value) == f"c.json: {field}: {detail}"


def test_loader_accepts_integers_for_floats_and_lists_for_tuples():
    config = config_from_dict(ScenarioConfig, {"environment": {"Ke": 1, "x0": [0, 0]}, "arm": {"masses": [1, 1.3]},
                                               "dob": {"tau_max": [5, 4]}})
    assert config.environment.Ke == 1.0 and isinstance(config.environment.Ke, float)
    assert config.arm.masses == (1.0, 1.3) and config.dob.tau_max == (5.0, 4.0)


# ----------------------------------------------------------------------------------------------
# YAML configurations (Drake's scenario-file convention): the same checker, the same one-line errors
# ----------------------------------------------------------------------------------------------
def _yaml(tmp_path: Path, text: str, name: str = "scenario.yaml") -> str:
    (tmp_path / name).write_text(text)
    return name


def test_yaml_typo_key_suggests_the_closest_field(tmp_path):
    name = _yaml(tmp_path, "environment:\n  Kee: 0.4\n")
    line = _assert_refused(_run(tmp_path, "--config", name, "--out", "out"))
    assert line == "error: scenario.yaml: unknown configuration key 'environment.Kee'; did you mean 'environment.Ke'?"
    assert not (tmp_path / "out").exists()


def test_yaml_quoted_number_is_refused(tmp_path):
    name = _yaml(tmp_path, 'environment:\n  Ke: "0.4"\n', name="scenario.yml")
    line = _assert_refused(_run(tmp_path, "--config", name, "--out", "out"))
    assert line == 'error: scenario.yml: environment.Ke: expected a number, got the string "0.4"'
    assert not (tmp_path / "out").exists()


def test_yaml_exponent_without_a_dot_gets_a_hint(tmp_path):
    name = _yaml(tmp_path, "learner:\n  gamma: 1e-3\n")   # YAML 1.1: a string, not a float
    line = _assert_refused(_run(tmp_path, "--config", name, "--out", "out"))
    assert line == ('error: scenario.yaml: learner.gamma: expected a number (YAML reads 1e-3 as a string: '
                    'write 1.0e-3), got the string "1e-3"')


def test_yaml_syntax_error_names_file_line_and_column(tmp_path):
    name = _yaml(tmp_path, "environment:\n  Ke: [0.4\nlearner: {}\n")
    line = _assert_refused(_run(tmp_path, "--config", name, "--out", "out"))
    assert line.startswith("error: scenario.yaml: line 3, column 8: invalid YAML: ")
    assert not (tmp_path / "out").exists()


def test_yaml_range_check_names_the_field(tmp_path):
    name = _yaml(tmp_path, "learner:\n  gamma: 1.5\n")
    _assert_refused(_run(tmp_path, "--config", name, "--out", "out"), "scenario.yaml: learner.gamma", "(0, 1)", "1.5")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name, text, expected", [
    ("top.json", '{\n  "duration": 0.5,\n  "T": 0.01,\n  "duration": 0.2\n}\n',
     "error: top.json: duration: duplicated key (lines 2 and 4)"),
    ("nested.json", '{"duration": 0.2, "environment": {\n  "Ke": 0.8,\n  "Ce_offset": 0.2,\n  "Ke": 0.4}}\n',
     "error: nested.json: environment.Ke: duplicated key (lines 2 and 4)"),
    ("top.yaml", "duration: 0.5\nlearner:\n  gamma: 0.98\nduration: 0.2\n",
     "error: top.yaml: duration: duplicated key (lines 1 and 4)"),
    ("nested.yml", "duration: 0.2\nenvironment:\n  Ke: 0.8\n  x0: [0.0, 0.001]\n  'Ke': 0.4\n",
     "error: nested.yml: environment.Ke: duplicated key (lines 3 and 5)"),
])
def test_duplicated_key_is_refused_with_its_lines(tmp_path, name, text, expected):
    """Both parsers keep the last of two equal keys; the file is refused instead, before anything is written
    (each file is a valid 0.2 s scenario once the duplicate is removed)."""
    (tmp_path / name).write_text(text)
    line = _assert_refused(_run(tmp_path, "--config", name, "--out", "out", "--part", "cartesian"))
    assert line == expected
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("suffix", [".json", ".yaml"])
def test_list_of_another_length_blames_the_field_the_file_set(tmp_path, suffix):
    text = json.dumps({"arm": {"masses": [1.0]}}) if suffix == ".json" else "arm:\n  masses: [1.0]\n"
    (tmp_path / f"one_mass{suffix}").write_text(text)
    line = _assert_refused(_run(tmp_path, "--config", f"one_mass{suffix}", "--out", "out"))
    assert line.startswith(f"error: one_mass{suffix}: arm.masses: expected 2 entries like arm.lengths, "
                           "arm.com_distances, arm.inertias, arm.q0 (not set in this file), got 1")
    assert not (tmp_path / "out").exists()


def test_list_lengths_set_together_are_accepted():
    one_link = {"masses": [1.0], "lengths": [0.3], "com_distances": [0.15], "inertias": [0.01], "q0": [0.5]}
    with pytest.raises(ConfigError) as caught:   # the arm is consistent; the scenario's 2-joint sections are not
        config_from_dict(ScenarioConfig, {"arm": one_link}, source="c.json")
    assert caught.value.field != "arm.masses" and "arm.lengths" not in str(caught.value)


def test_yaml_scenario_runs_and_its_values_reach_metrics_json(tmp_path):
    name = _yaml(tmp_path, "# Drake-style scenario file\nduration: 0.5\nenvironment:\n  Ke: 0.8\n  x0: [0.0, 0.001]\n"
                           "learner:\n  gamma: 0.98\nexploration:\n  seed: 7\n")
    process = _run(tmp_path, "--config", name, "--out", "out", "--part", "cartesian")
    assert process.returncode == 0, process.stderr
    # --quiet: nothing on stderr but, at most, the one documented note line about Graphviz (printed on a
    # machine without it when the run draws diagram pictures), once, verbatim
    assert process.stderr.splitlines() in ([], [_script("reproduce_paper").GRAPHVIZ_NOTE]), process.stderr
    config = json.loads((tmp_path / "out" / "metrics.json").read_text())["config"]
    assert config["duration"] == 0.5 and config["environment"]["Ke"] == 0.8
    assert config["environment"]["x0"] == [0.0, 0.001]
    assert config["learner"]["gamma"] == 0.98 and config["exploration"]["seed"] == 7


# ----------------------------------------------------------------------------------------------
# the other scripts' output conventions
# ----------------------------------------------------------------------------------------------
def _script(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_linearize_says_which_unstable_case_is_expected_and_why():
    verdict = _script("linearize").verdict
    assert verdict("drake_model_error_at_q0", 0.749949) == "stable"
    expected = verdict("held_outputs_model_error_at_q0", 1.342773)   # the measured rho (docs/linearization.md)
    assert expected.startswith("UNSTABLE, expected") and "one sample late" in expected
    assert "NOT EXPECTED" in verdict("drake_model_error_at_q0", 1.01)


def test_benchmark_header_on_stdout_progress_on_stderr(tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg")
    process = subprocess.run([sys.executable, str(ROOT / "scripts" / "benchmark.py"), "--quick", "--duration", "0.2",
                              "--rows", "cartesian", "--mc-runs", "0", "--out", str(tmp_path / "b")],
                             capture_output=True, text=True, timeout=300, env=env)
    assert process.returncode == 0, process.stderr
    lines = process.stdout.splitlines()
    assert lines[0] == "benchmark: 0.2 s simulated, 1 repeat(s), T = 0.01 s"   # the header comes first
    assert not any("round" in line for line in lines) and "| cartesian |" in process.stdout
    assert "round 1/1 cartesian" in process.stderr
    assert (tmp_path / "b" / "benchmark.json").exists()


def test_benchmark_usage_error_is_one_line(tmp_path):
    process = subprocess.run([sys.executable, str(ROOT / "scripts" / "benchmark.py"), "--rows", "fulll",
                              "--out", str(tmp_path / "b")], capture_output=True, text=True, timeout=120)
    lines = process.stderr.splitlines()
    assert process.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: --rows: expected row names")
    assert not (tmp_path / "b").exists()
    helped = subprocess.run([sys.executable, str(ROOT / "scripts" / "benchmark.py"), "--help"], capture_output=True,
                            text=True, timeout=120)
    assert "--debug" in helped.stdout and "issue" not in helped.stdout
