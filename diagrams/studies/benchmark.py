"""The benchmark behind ``scripts/benchmark.py``: its rows, how each is timed, and ``benchmark.json``
(what is measured and how: docs/performance.md; the script's docstring lists the rows).

- :func:`measure` times rows (diagram factories) in interleaved rounds on fresh simulators;
  :func:`time_run` one run (Initialize + AdvanceTo, build excluded), :func:`live_torques` the live
  run the trajectory floor replays.
- :func:`block_costs`: microseconds per tick of each Python block on a context taken from a
  simulated state; :func:`lmi_time`, :func:`monte_carlo_time`, :func:`controller_tick`: the LMI
  design, the Monte-Carlo study (``scripts/robustness.py`` as a subprocess), the LCM controller's tick.
- :data:`ROWS`, :data:`PANDA_ROWS`, :func:`panda_rows`, :func:`panda_setup`: the rows;
  :func:`run_benchmark` measures the chosen ones, writes ``DIR/benchmark.json`` and prints the table.

The floors (the same diagrams with Drake systems in place of the Python blocks) are
:mod:`diagrams.studies.benchmark_floors`.
"""
from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator

from diagrams import cli
from diagrams.wiring.cartesian import build_cartesian_diagram
from diagrams.config import ScenarioConfig
from diagrams.wiring.full import build_full_diagram, design_controller, nominal_model
from diagrams.run.monitor import DivergenceMonitor
from diagrams.run.lockstep import lcm_episode   # controller_tick
from diagrams.run.robot_run import design_robot_controller, robot_scenario
from diagrams.wiring.robot_contact import robot_contact_scenario
from diagrams.run.simulate import configure_integrator
from diagrams.studies.benchmark_floors import (build_floor_diagram, build_panda_diagram, count_python_blocks,
                                               floor_contact_force)
from diagrams.studies.benchmark_null import build_null_panda, build_null_two_link, structure_bounds
from systems.nominal_model import nominal_model_from_robot
from systems.robot import RobotLoadError, example_robot_data_root, load_robot
from systems.qlearning import exogenous_lqr_gain

PANDA_BOUNDS = (8.53, 0.395)     # wbar, dbar [N m] of the default 130 s Panda run's design (docs/robots.md)


# ----------------------------------------------------------------------------------------------
# timing
# ----------------------------------------------------------------------------------------------
def time_run(diagram, config, duration: float, monitor: bool, max_step: float | None = None
             ) -> tuple[float, dict | None]:
    """Wall seconds of Initialize + AdvanceTo(duration) on a fresh simulator (build excluded), and
    the integrator's counts (None without continuous state). ``max_step`` [s]: the integrator's
    maximum step instead of T (the floor at the live run's step count)."""
    simulator = Simulator(diagram)
    continuous = diagram.CreateDefaultContext().num_continuous_states() > 0
    if continuous:
        configure_integrator(simulator, config)
        if max_step is not None:
            simulator.get_mutable_integrator().set_maximum_step_size(float(max_step))
    if monitor:
        simulator.set_monitor(DivergenceMonitor(diagram))
    start = time.perf_counter()
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    wall = time.perf_counter() - start
    return wall, (integrator_counts(simulator) if continuous else None)


def live_torques(config, design, model, duration: float) -> tuple[dict, dict]:
    """{loop: (sample times, logged torques, logged states)} of one live run of the full diagram
    (for the trajectory floor, :func:`_trajectory_controller`) and that run's integrator counts."""
    diagram, handles = build_full_diagram(config, design, model)
    simulator = Simulator(diagram)
    configure_integrator(simulator, config)
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    context = simulator.get_context()
    torques = {}
    for name, loop in handles.loops.items():
        log = loop.torque_log.FindLog(context)
        states = loop.state_log.FindLog(context).data().T.copy()
        torques[name] = (log.sample_times().copy(), log.data().T.copy(), states)
    return torques, integrator_counts(simulator)


def integrator_counts(simulator) -> dict:
    integrator = simulator.get_integrator()
    return {"steps": int(integrator.get_num_steps_taken()),
            "derivative_evaluations": int(integrator.get_num_derivative_evaluations())}


def summary(values: list[float]) -> dict:
    return {"median": float(statistics.median(values)), "min": float(min(values)), "max": float(max(values)),
            "runs": [float(v) for v in values]}


def measure(rows: dict, config, duration: float, repeats: int, warmup: float, log=lambda text: None) -> dict:
    """Interleaved repeats (each row once per round, so background load hits all rows alike);
    ``log(text)`` receives one progress line per timed run."""
    walls: dict = {name: [] for name in rows}
    counts: dict = {}
    for name, (factory, monitor, *max_step) in rows.items():
        time_run(factory(), config, warmup, monitor, *max_step)         # warm-up: imports, caches, JIT of numpy paths
    for round_index in range(repeats):
        for name, (factory, monitor, *max_step) in rows.items():
            wall, counts[name] = time_run(factory(), config, duration, monitor, *max_step)
            walls[name].append(wall)
            log(f"  round {round_index + 1}/{repeats} {name:16s} {wall:8.3f} s")
    n_ticks = int(round(duration / config.T))
    result = {}
    for name, values in walls.items():
        s = summary(values)
        result[name] = {"wall_s": s, "simulated_s": duration, "real_time_factor": duration / s["median"],
                        "us_per_control_step": 1e6 * s["median"] / n_ticks, "control_steps": n_ticks,
                        "integrator": counts[name]}
    return result


def _time_calls(function, count: int, repeats: int) -> float:
    """Median over ``repeats`` of the mean microseconds per call of ``function(i)``, i = 0..count-1."""
    values = []
    for _ in range(repeats):
        start = time.perf_counter()
        for i in range(count):
            function(i)
        values.append(1e6 * (time.perf_counter() - start) / count)
    return float(statistics.median(values))


def block_costs(config, design, model, count: int, repeats: int) -> dict:
    """Microseconds per tick of each Python block on a state taken from a 3 s simulation."""
    diagram, handles = build_full_diagram(config, design, model)
    simulator = Simulator(diagram)
    configure_integrator(simulator, config)
    simulator.AdvanceTo(3.0)
    root = simulator.get_context()
    T, t0 = config.T, root.get_time()

    def standalone(system):
        """A fresh context of ``system`` with the simulated state and inputs fixed to their values."""
        context = system.CreateDefaultContext()
        sub = system.GetMyContextFromRoot(root)
        context.SetTimeStateAndParametersFrom(sub)
        for i in range(system.num_input_ports()):
            port = system.get_input_port(i)
            port.FixValue(context, port.Eval(sub))
        return context

    def per_tick(system, outputs):
        """One tick: time advanced, state re-set and inputs re-fixed (so every cache entry is stale),
        all ``outputs`` evaluated once and the discrete update computed. The cost of the
        invalidation alone (same loop without the evaluations) is subtracted."""
        context = standalone(system)
        ports = [system.GetOutputPort(name) for name in outputs]
        inputs = [(system.get_input_port(i), system.get_input_port(i).Eval(context))
                  for i in range(system.num_input_ports())]
        groups = [(i, context.get_discrete_state(i).value().copy()) for i in range(context.num_discrete_state_groups())]
        has_update = bool(groups)

        def invalidate(i):
            context.SetTime(t0 + (i + 1) * T)
            for group, value in groups:
                context.get_mutable_discrete_state(group).SetFromVector(value)
            for port, value in inputs:
                port.FixValue(context, value)

        def call(i):
            invalidate(i)
            for port in ports:
                port.Eval(context)
            if has_update:
                system.EvalUniquePeriodicDiscreteUpdate(context)
        return max(0.0, _time_calls(call, count, repeats) - _time_calls(invalidate, count, repeats))

    learned, lqr = handles.learned.impedance, handles.lqr.impedance
    costs = {
        "qlearning_block": per_tick(learned, ["interaction_force", "gain", "cost_to_go"]),
        "lqr_block": per_tick(lqr, ["interaction_force", "gain", "cost_to_go"]),
        "environment": per_tick(handles.learned.environment, ["next_position", "oracle", "parameters"]),
        "ik_reference": per_tick(handles.reference, ["reference", "next_reference"]),
        "dob_update": per_tick(handles.loops["dob"].controller, []),
        "pd_update": per_tick(handles.loops["pd"].controller, []),
        "interaction_torque": per_tick(handles.loops["dob"].interaction, ["generalized_force"]),
    }
    # the learner's math alone (one axis, one transition), without Drake
    learner = learned.learner
    state = learned.learner_states(learned.GetMyContextFromRoot(root))[0].copy()
    eta, eta_next = np.array([0.01, 0.05]), np.array([0.011, 0.05])
    costs["axis_learner_update_math"] = _time_calls(lambda i: learner.update(state, eta, 0.1, eta_next),
                                                    count, repeats)
    Wd, Ud = config.exosystem.Wd_matrix, config.exosystem.Ud_matrix
    costs["lqr_gain_math"] = _time_calls(
        lambda i: exogenous_lqr_gain(1.0 - T * 0.4 / (0.11 + 1e-6 * i), -T / (0.11 + 1e-6 * i), Wd, Ud,
                                     config.learner.S, config.learner.R, config.learner.gamma), count, repeats)
    return costs


def lmi_time(config, model, wbar, dbar, repeats) -> dict:
    values = []
    for _ in range(repeats):
        start = time.perf_counter()
        design_controller(config, model, wbar, dbar)
        values.append(time.perf_counter() - start)
    return summary(values)


def monte_carlo_time(runs: int, duration: float, workers: int, script: Path) -> dict:
    """Wall seconds of ``scripts/robustness.py --runs R --duration D --workers W`` (``script``: its
    path; a subprocess, so the spawn of the workers, imports and the CSV / figure writing are
    included), run from the repository root ``script.parents[1]``."""
    import os
    import tempfile

    with tempfile.TemporaryDirectory() as out:
        env = {**os.environ, "MPLBACKEND": "Agg"}
        command = [sys.executable, str(script), "--out", out, "--runs", str(runs),
                   "--duration", f"{duration:g}", "--workers", str(workers), "--quiet"]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        subprocess.run(command, check=True, env=env, cwd=str(Path(script).resolve().parents[1]),
                       stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - start
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    # cpu_s: user + system seconds of the driver and its workers (on a shared machine the wall
    # time also holds the waits for a core; cpu_s / wall_s near the worker count means no wait)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"runs": runs, "duration_s": duration, "workers": workers, "wall_s": wall, "cpu_s": cpu}


def controller_tick(duration: float, wbar: float = 8.53, dbar: float = 0.395) -> dict:
    """``controller_tick_us``: the LCM controller diagram of the Panda alone, as
    ``scripts/panda_controller.py`` runs it (learned loop, smoother, IK, DOB, safety block, status
    decoding, command encoding; no LQR twin, which only serves the metrics;
    ``diagrams.wiring.lcm_controller``) per 10 ms tick of a lock-step run of ``duration`` s against
    the simulated station (``diagrams.run.lockstep``; the station is not counted): wall and CPU
    microseconds per tick, median, 99th percentile and max (tick 0 included), against the period."""
    config = robot_scenario("panda", duration=duration)
    robot = load_robot(config.robot)
    model = nominal_model_from_robot(robot, config.T)
    design = design_robot_controller(config, robot, model, wbar, dbar)
    step = lcm_episode(config, robot, design, model, "dob", duration, False, None, True, "benchmark")
    wall, cpu = 1e6 * np.asarray(step.tick_wall_s), 1e6 * np.asarray(step.tick_cpu_s)
    return {"median_us": float(np.median(wall)), "max_us": float(np.max(wall)), "cpu_median_us": float(np.median(cpu)),
            "cpu_max_us": float(np.max(cpu)), "p99_us": float(np.percentile(wall, 99)),
            "cpu_p99_us": float(np.percentile(cpu, 99)), "ticks": int(len(wall)),
            "period_us": 1e6 * config.T, "simulated_s": duration}


ROWS = ("full", "dob_only", "cartesian", "floor", "floor_dob_only", "floor_cartesian", "floor_trajectory",
        "floor_trajectory_dob_only", "null_full", "null_dob_only", "null_cartesian", "controller_tick", "panda_full",
        "floor_panda_full", "null_panda_full", "panda_contact", "floor_panda_contact", "null_panda_contact",
        "floor_panda_contact_live_steps")
#: the Panda rows: name -> (mode, kind): "live" (the certified run's diagram), "floor" (Drake stand-ins),
#: "null" (:mod:`diagrams.studies.benchmark_null`), "live_steps" (the floor at the live row's step count)
PANDA_ROWS = {"panda_full": ("paper", "live"), "floor_panda_full": ("paper", "floor"),
              "null_panda_full": ("paper", "null"), "panda_contact": ("contact", "live"),
              "floor_panda_contact": ("contact", "floor"), "null_panda_contact": ("contact", "null"),
              "floor_panda_contact_live_steps": ("contact", "live_steps")}


#: the rows that load the Panda (the ``[robots]`` extra, example-robot-data)
ROBOT_ROWS = (*PANDA_ROWS, "controller_tick")


def rows_without_robots(wanted: list[str]) -> tuple[list[str], list[str]]:
    """(the rows of ``wanted`` that can run, the Panda rows skipped): all of them when
    example-robot-data is installed; else the :data:`ROBOT_ROWS` are dropped, with one ``note:`` line
    on stderr (also under ``--quiet``) naming them and what to install."""
    skipped = [name for name in wanted if name in ROBOT_ROWS]
    if not skipped:
        return list(wanted), []
    try:
        example_robot_data_root()
    except RobotLoadError:
        print(f"note: example-robot-data is not installed (pip install -e \".[robots]\"): skipping the Panda rows "
              f"{', '.join(skipped)}", file=sys.stderr, flush=True)
        return [name for name in wanted if name not in ROBOT_ROWS], skipped
    return list(wanted), []


def panda_rows(wanted: list[str], durations: dict, repeats: int, log) -> dict:
    """The Panda rows among ``wanted`` (:data:`PANDA_ROWS`), measured like the others (interleaved
    rounds, medians; monitor on for the live diagrams, off for the floors and null rows), each mode over
    its own ``durations[mode]`` [s]. One sector design serves both modes when their DOB inputs agree.
    ``floor_panda_contact_live_steps`` is measured after the others: the contact floor with the
    integrator's maximum step T x (ticks / steps of the live run of ``panda_contact``, from a run of
    its own when that row is not wanted), i.e. Drake's own cost at the live run's step count."""
    results, designs = {}, {}
    for mode in ("paper", "contact"):
        rows = [name for name in wanted if name in PANDA_ROWS and PANDA_ROWS[name][0] == mode]
        if not rows:
            continue
        config, robot, model, _ = setup = panda_setup(mode, durations[mode], designs)
        factories = {name: panda_factory(setup, mode, PANDA_ROWS[name][1]) for name in rows
                     if PANDA_ROWS[name][1] != "live_steps"}
        results.update(measure(factories, config, durations[mode], repeats, warmup=min(1.0, durations[mode]), log=log))
        for name in factories:
            results[name]["python_blocks"] = count_python_blocks(factories[name][0]())
        if "floor_panda_contact_live_steps" in rows:
            results.update(_floor_at_live_steps(setup, results.get("panda_contact"), durations[mode], repeats, log))
        if "floor_panda_contact" in rows:   # the floor's arm is in the medium: its force, from one more run
            force = floor_contact_force(setup, durations[mode])
            results["floor_panda_contact"]["mean_abs_force_N"] = force["mean_abs_force_N"]
            results["floor_panda_contact"]["mean_abs_force_per_axis_N"] = force["mean_abs_force_per_axis_N"]
    return results


def panda_factory(setup: tuple, mode: str, kind: str) -> tuple:
    """(diagram factory, monitor on) of the Panda row of ``mode`` and ``kind`` (:data:`PANDA_ROWS`)."""
    if kind == "null":
        return (lambda: build_null_panda(setup, mode)), False
    return (lambda: build_panda_diagram(setup, mode, kind != "live")), kind == "live"


def _floor_at_live_steps(setup: tuple, live: dict | None, duration: float, repeats: int, log) -> dict:
    """``floor_panda_contact_live_steps`` (:func:`panda_rows`), with ``live_steps`` (the live run's
    integrator steps) and ``max_step_s``."""
    config = setup[0]
    if live is None:
        live = {"integrator": time_run(build_panda_diagram(setup, "contact"), config, duration, True)[1]}
    steps = live["integrator"]["steps"]
    max_step = duration / steps
    row = {"floor_panda_contact_live_steps": (lambda: build_panda_diagram(setup, "contact", True), False, max_step)}
    result = measure(row, config, duration, repeats, warmup=min(1.0, duration), log=log)
    result["floor_panda_contact_live_steps"].update(live_steps=int(steps), max_step_s=float(max_step))
    return result


def panda_durations(args: argparse.Namespace, duration: float) -> dict:
    """Simulated seconds of the Panda rows per mode: the options, else ``duration`` with ``--quick`` or
    ``--duration``, else 130 s (paper: the ``--robot panda`` run) and 20 s (contact)."""
    short = args.quick or args.duration is not None
    return {"paper": args.panda_duration or (duration if short else 130.0),
            "contact": args.panda_contact_duration or (duration if short else 20.0)}


def panda_setup(mode: str, duration: float, designs: dict) -> tuple:
    """(config, robot, nominal model, design) of the Panda row of ``mode`` (``"paper"``: the default
    scenario of ``--robot panda``; ``"contact"``: its contact scenario) over ``duration`` [s], with the
    sector design at :data:`PANDA_BOUNDS` (the calibration runs are not part of a row), reused from
    ``designs`` when one was made for the same model and DOB inputs."""
    config = robot_scenario("panda", duration=duration) if mode == "paper" else robot_contact_scenario(
        "panda", duration=duration)
    robot = load_robot(config.robot)
    model = nominal_model_from_robot(robot, config.T)
    key = (config.dob.observer_pole, config.dob.solver, model.Phi.tobytes(), model.Gamma.tobytes())
    if key not in designs:
        designs[key] = design_robot_controller(config, robot, model, *PANDA_BOUNDS)
    return config, robot, model, designs[key]


def progress_printer(quiet: bool):
    """The progress printer: one line on stderr (nothing with ``quiet``)."""
    return (lambda text: None) if quiet else (lambda text: print(text, file=sys.stderr, flush=True))


def two_link_factories(config, design, model, torques: dict | None) -> dict:
    """{row: (diagram factory, monitor on)} of the two-link rows (``torques``: the live run the
    trajectory floors replay, :func:`live_torques`; None when no trajectory floor is wanted)."""
    return {
        "full": (lambda: build_full_diagram(config, design, model)[0], True),
        "dob_only": (lambda: build_full_diagram(config, design, model, ("dob",), include_lqr=False)[0], True),
        "cartesian": (lambda: build_cartesian_diagram(config)[0], True),
        "floor": (lambda: build_floor_diagram(config), False),
        "floor_dob_only": (lambda: build_floor_diagram(config, ("dob",), include_lqr=False), False),
        "floor_cartesian": (lambda: build_floor_diagram(config, joint=False), False),
        "floor_trajectory": (lambda: build_floor_diagram(config, torques=torques), False),
        "floor_trajectory_dob_only": (
            lambda: build_floor_diagram(config, ("dob",), include_lqr=False, torques=torques), False),
        **{f"null_{row}": ((lambda row=row: build_null_two_link(config, design, model, row)), False)
           for row in ("full", "dob_only", "cartesian")},
    }


#: (row, its floor, key suffix): ``benchmark.json`` holds ``<row>_<suffix>`` = the ratio of their medians
FLOOR_PAIRS = (("full", "floor", "over_floor"), ("dob_only", "floor_dob_only", "over_floor"),
               ("cartesian", "floor_cartesian", "over_floor"), ("full", "floor_trajectory", "over_trajectory_floor"),
               ("dob_only", "floor_trajectory_dob_only", "over_trajectory_floor"),
               ("panda_full", "floor_panda_full", "over_floor"), ("panda_contact", "floor_panda_contact", "over_floor"),
               ("null_full", "floor", "over_floor"), ("null_dob_only", "floor_dob_only", "over_floor"),
               ("null_cartesian", "floor_cartesian", "over_floor"), ("null_panda_full", "floor_panda_full", "over_floor"),
               ("null_panda_contact", "floor_panda_contact", "over_floor"))


def collect(args: argparse.Namespace, config, repeats: int, progress, robustness_script: Path) -> dict:
    """Every number of ``benchmark.json`` for the parsed options ``args`` of ``scripts/benchmark.py``
    (``rows``, ``quick``, ``wbar``, ``dbar``, ``mc_runs``, ``mc_duration``, ``mc_workers``,
    ``panda_duration``, ``panda_contact_duration``) on ``config`` (its duration is the rows'). Without
    example-robot-data the Panda rows are skipped (:func:`rows_without_robots`; ``skipped_rows``)."""
    duration = config.duration
    wanted, skipped = rows_without_robots(args.rows)
    model = nominal_model(config)
    lmi = lmi_time(config, model, args.wbar, args.dbar, repeats)
    design = design_controller(config, model, args.wbar, args.dbar)
    torques, live_counts = None, None
    if any(name.startswith("floor_trajectory") for name in wanted):
        progress("  live run for the trajectory floor (torques of every loop)")
        torques, live_counts = live_torques(config, design, model, duration)
    factories = two_link_factories(config, design, model, torques)
    rows = {name: factories[name] for name in wanted if name != "controller_tick" and name not in PANDA_ROWS}
    results = measure(rows, config, duration, repeats, warmup=min(1.0, duration), log=progress)
    results.update(panda_rows(wanted, panda_durations(args, duration), repeats, progress))   # example-robot-data
    blocks = block_costs(config, design, model, count=200 if args.quick else 2000, repeats=max(3, repeats))
    mc_runs = args.mc_runs if args.mc_runs is not None else (2 if args.quick else 40)
    mc_duration = args.mc_duration if args.mc_duration is not None else (6.0 if args.quick else 20.0)
    monte_carlo = None
    if mc_runs > 0:
        progress(f"  monte_carlo: {mc_runs} runs x {mc_duration:g} s on {args.mc_workers} workers")
        monte_carlo = monte_carlo_time(mc_runs, mc_duration, args.mc_workers, robustness_script)
        progress(f"  monte_carlo {monte_carlo['wall_s']:8.1f} s")
    data = {**results,
            "duration_s": duration, "repeats": repeats, "quick": bool(args.quick),
            "blocks_us_per_call": blocks, "lmi_design_s": lmi["median"], "lmi_design_s_stats": lmi,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "monte_carlo": monte_carlo, "skipped_rows": skipped,
            "definitions": "docs/performance.md; full = build_full_diagram(ScenarioConfig()) with dob, no_dob, pd "
                           "and the LQR twin, RK3 accuracy 1e-6, DivergenceMonitor on; floor = same topology with "
                           "Drake systems in place of every Python block, no monitor"}
    for name, floor, suffix in FLOOR_PAIRS:
        if name in results and floor in results:
            data[f"{name}_{suffix}"] = results[name]["wall_s"]["median"] / results[floor]["wall_s"]["median"]
    data.update(structure_bounds(results))
    data["integrator_full_live_run"] = live_counts
    if "controller_tick" in wanted:   # the LCM controller of the Panda alone (needs example-robot-data)
        data["controller_tick_us"] = controller_tick(min(duration, 20.0))
    return data


def print_table(data: dict) -> None:
    """The result table of ``data`` (:func:`collect`) on stdout: one line per timed row (in the order
    measured), the floor ratios, the per-block costs, the Monte-Carlo row, the controller tick, the
    LMI design and the peak RSS."""
    print()
    print("| row | wall median [s] (min-max) | simulated [s] | real-time factor | us / control step |")
    print("|---|---|---|---|---|")
    for name in [key for key in data if key in ROWS]:
        w, row = data[name]["wall_s"], data[name]
        print(f"| {name} | {w['median']:.3f} ({w['min']:.3f}-{w['max']:.3f}) | {row['simulated_s']:g} | "
              f"{row['real_time_factor']:.1f}x | {row['us_per_control_step']:.0f} |")
    for key in [key for key in data if key.endswith("over_floor") or key.endswith("over_trajectory_floor")]:
        print(f"{key}: {data[key]:.2f}")
    for key, value in data.get("measured", {}).items():
        print(f"{key}: {value:.2f}")
    for key, value in data.get("lower_bounds", {}).items():
        print(f"lower bound of {key} (the block structure's, docs/performance.md): {value:.2f}")
    blocks = data["blocks_us_per_call"]
    print("per-block cost [us per tick]: " + ", ".join(f"{k} {v:.1f}" for k, v in blocks.items()))
    monte_carlo = data["monte_carlo"]
    if monte_carlo is not None:
        print(f"monte_carlo: {monte_carlo['runs']} runs x {monte_carlo['duration_s']:g} s on "
              f"{monte_carlo['workers']} workers: {monte_carlo['wall_s']:.1f} s wall, {monte_carlo['cpu_s']:.1f} s CPU")
    tick = data.get("controller_tick_us")
    if tick is not None:
        print(f"| controller_tick_us (LCM, Panda) | median {tick['median_us']:.0f}, max {tick['max_us']:.0f} "
              f"(CPU {tick['cpu_median_us']:.0f} / {tick['cpu_max_us']:.0f}) of {tick['period_us']:.0f} us |")
    lmi = data["lmi_design_s_stats"]
    print(f"LMI design: {lmi['median']:.3f} s (min {lmi['min']:.3f}, max {lmi['max']:.3f})")
    print(f"peak RSS: {data['peak_rss_mb']:.0f} MB")


def run_benchmark(args: argparse.Namespace, robustness_script: Path) -> int:
    """``scripts/benchmark.py`` after its options are parsed (``args``, see :func:`collect`; ``out``,
    ``duration``, ``repeats``, ``quiet``): the header on stdout, progress on stderr, every number in
    ``DIR/benchmark.json``, the table on stdout. ``robustness_script``: ``scripts/robustness.py``,
    run by the Monte-Carlo row. Returns the exit status 0."""
    progress = progress_printer(args.quiet)
    duration = args.duration if args.duration is not None else (2.0 if args.quick else 251.4)
    repeats = args.repeats if args.repeats is not None else (1 if args.quick else 3)
    out = cli.make_output_directory(args.out)
    config = ScenarioConfig(duration=duration)
    print(f"benchmark: {duration:g} s simulated, {repeats} repeat(s), T = {config.T:g} s", flush=True)
    data = collect(args, config, repeats, progress, robustness_script)
    with open(out / "benchmark.json", "w", encoding="utf-8") as handle:
        json.dump(data, handle, indent=2)
    print_table(data)
    print(f"wrote {out / 'benchmark.json'}")
    return 0
