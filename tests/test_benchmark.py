"""scripts/benchmark.py --quick runs end to end and writes benchmark.json with the documented keys."""
import json
import subprocess
import sys
from pathlib import Path

from tests.robots import needs_panda

ROOT = Path(__file__).resolve().parents[1]


@needs_panda                      # --quick runs the Panda rows too (scripts/benchmark.py: panda_rows)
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


def test_benchmark_quick_writes_the_panda_rows(tmp_path):
    """The Panda rows (scripts/benchmark.py --rows ...): the live diagrams run Python blocks, their
    floors none, and the documented keys are the ratios of the medians."""
    from tests.robots import REASON, robots_available as _robots_available
    if not _robots_available():
        import pytest
        pytest.skip(REASON)
    rows = "panda_full,floor_panda_full,panda_contact,floor_panda_contact"
    completed = subprocess.run([sys.executable, str(ROOT / "scripts" / "benchmark.py"), "--quick", "--duration", "0.3",
                                "--mc-runs", "0", "--rows", rows, "--out", str(tmp_path)],
                               capture_output=True, text=True, timeout=300)
    assert completed.returncode == 0, completed.stderr[-3000:]
    data = json.loads((tmp_path / "benchmark.json").read_text())
    for live in ("panda_full", "panda_contact"):
        floor = f"floor_{live}"
        assert data[live]["simulated_s"] == 0.3 and data[floor]["simulated_s"] == 0.3
        assert data[live]["python_blocks"] > 0 and data[floor]["python_blocks"] == 0
        ratio = data[live]["wall_s"]["median"] / data[floor]["wall_s"]["median"]
        assert abs(data[f"{live}_over_floor"] - ratio) <= 1e-12 * ratio
    assert "| panda_full |" in completed.stdout and "panda_contact_over_floor" in completed.stdout


def test_the_panda_floor_keeps_every_drake_system_and_swaps_every_python_block():
    """Independent of the benchmark's own counter: every subsystem of the floor is a pydrake class, the
    floor keeps the live diagram's Drake systems (plants, loggers, sources, holds: the same multiset of
    class names outside the swapped blocks), and its plants stay near q0 under the PD stand-in: within
    0.1 rad over 1 s (the PD's steady offset under d(t)'s constant part and the true arm's +20 % links
    and payload is 0.053 rad on joint 7, whose Kp = M_77 wn^2 is the smallest), as the 2-link floor's
    plants stay at rest; a constant-torque stand-in lets the arm fall by more than that."""
    from tests.robots import REASON, robots_available as _robots_available
    import numpy as np
    import pytest
    if not _robots_available():
        pytest.skip(REASON)
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import Diagram
    from diagrams.studies.benchmark import panda_setup
    from diagrams.studies.benchmark_floors import build_panda_diagram
    setup = panda_setup("paper", 1.0, {})
    live = build_panda_diagram(setup, "paper")
    floor = build_panda_diagram(setup, "paper", floor=True)

    def python_leaves(system) -> list:   # leaf systems defined outside pydrake, at any depth
        if isinstance(system, Diagram):
            return [leaf for child in system.GetSystems() for leaf in python_leaves(child)]
        return [] if type(system).__module__.startswith("pydrake") else [system]

    swapped = {s.get_name() for s in live.GetSystems() if python_leaves(s)}
    assert len(swapped) >= 10 and python_leaves(floor) == []
    # every other subsystem (plants, loggers, Drake sources and holds, the Python-defined diagrams of
    # Drake systems only: smoother, exosystem) is in the floor as in the live diagram
    def kept(diagram):   # (name, class); Drake names unnamed systems by address: the class alone then
        return sorted(("" if "@" in s.get_name() else s.get_name(), type(s).__name__) for s in diagram.GetSystems()
                      if s.get_name() not in swapped)

    assert kept(floor) == kept(live)
    assert {s.get_name() for s in floor.GetSystems()} >= swapped
    plants = [s for s in floor.GetSystems() if isinstance(s, MultibodyPlant)]
    assert len(plants) == 3
    simulator = Simulator(floor)
    simulator.AdvanceTo(1.0)
    q0 = np.asarray(setup[1].q0)
    for plant in plants:
        q = plant.GetPositions(plant.GetMyContextFromRoot(simulator.get_context()))
        assert float(np.max(np.abs(q - q0))) < 0.1


def test_without_example_robot_data_the_panda_rows_are_skipped_with_one_note(tmp_path):
    """``--quick`` without the ``[robots]`` extra (hidden as in tests/test_robots_optional.py): the Panda
    rows (and the LCM controller tick, the Panda's) are left out with one ``note:`` line naming them,
    the two-link row still runs and ``benchmark.json`` is written without them. Mutation check: before
    ``rows_without_robots`` this run ended in a RobotLoadError traceback and wrote no benchmark.json."""
    import os

    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=os.pathsep.join(
        [str(ROOT / "tests" / "robots_hidden"), str(ROOT), os.environ.get("PYTHONPATH", "")]))
    rows = "cartesian,panda_full,floor_panda_contact,controller_tick"
    completed = subprocess.run([sys.executable, str(ROOT / "scripts" / "benchmark.py"), "--quick", "--duration", "0.1",
                                "--mc-runs", "0", "--rows", rows, "--quiet", "--out", str(tmp_path)],
                               capture_output=True, text=True, timeout=300, env=env)
    assert completed.returncode == 0, completed.stderr[-3000:]
    lines = completed.stderr.splitlines()
    # one note for the skipped rows; the only other lines allowed are the LMI solver's notes (systems.notes)
    skipped = [line for line in lines if line.startswith("note: example-robot-data is not installed")]
    assert len(skipped) == 1, completed.stderr
    assert skipped[0].endswith("panda_full, floor_panda_contact, controller_tick")
    assert all(line in skipped or line.startswith("note: the vertex-form LMI design: the LMI solver reported")
               for line in lines), completed.stderr
    data = json.loads((tmp_path / "benchmark.json").read_text())
    assert data["cartesian"]["simulated_s"] == 0.1 and data["cartesian"]["wall_s"]["median"] > 0
    assert data["skipped_rows"] == ["panda_full", "floor_panda_contact", "controller_tick"]
    assert not {"panda_full", "floor_panda_contact", "controller_tick_us", "panda_contact_over_floor"} & set(data)
    assert "| cartesian |" in completed.stdout and "panda" not in completed.stdout
