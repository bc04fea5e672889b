"""The real-time runs of the two scripts, with their files (docs/hardware.md "Real time").

:func:`run_station` (``scripts/panda_station.py``): a :class:`~diagrams.run.realtime_station.RealtimeStation`
paced at T until it ends; ``station.csv`` and ``metrics.json["station"]`` (worst lateness, tick cost).
:func:`run_controller` (``scripts/panda_controller.py``): a
:class:`~diagrams.run.realtime_controller.RealtimeController` that waits for its first status, then runs
paced at T to the end of its hold; ``commands.csv`` (every command's stamp and the wall clock after
publishing) and ``metrics.json["controller"]`` (plus ``"stop"`` after a safety stop, which is raised).
:func:`run_both` runs the two in one process on one ``memq://`` bus, one tick of each per period (the
pacing test; a real deployment runs them as two processes on a network URL).

Before pacing, every object made at start (the diagrams, the robot, the design: ~83,000 objects) is moved
out of the garbage collector's reach (:func:`freeze_startup_objects`): a full collection of them took
147 ms here, 15 ticks without a status or a command, at a moment the collector chooses.
"""
from __future__ import annotations

import gc
import time
from pathlib import Path

from pydrake.lcm import DrakeLcm

from diagrams.config import ConfigError, ScenarioConfig
from diagrams.results.transport import write_station_csv
from diagrams.results.writers import write_metrics
from diagrams.run.lockstep import read_station_log
from diagrams.run.realtime import pace
from diagrams.run.realtime_controller import InterruptFlag, RealtimeController, fallback_hold
from diagrams.run.realtime_station import IDLE_EXIT_S, RealtimeStation
from systems.panda_stops import END_OF_RUN, INTERRUPTED, InterruptedStop, SafetyStop


def freeze_startup_objects() -> None:
    """Collect once, then exempt every object alive now from later collections (``gc.freeze``)."""
    gc.collect()
    gc.freeze()


def _station_ticks(config: ScenarioConfig, duration: float, wait_s: float) -> int:
    return int(round((wait_s + duration + IDLE_EXIT_S) / config.T)) + 2


def write_station_files(station: RealtimeStation, pace_log, out) -> dict:
    """``station.csv`` and ``metrics.json["station"]`` in ``out`` (when given); returns the metrics."""
    metrics = station.metrics(pace_log)
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        write_station_csv(read_station_log(station.handles, station.context), out / "station.csv")
        write_metrics(out / "metrics.json", station.config, {"station": metrics})
    return metrics


def run_station(config: ScenarioConfig, lcm, robot, duration: float, mode: str = "paper", wait_s: float = 120.0,
                out=None, clock=time.monotonic, sleep=time.sleep, wall_clock=time.time) -> dict:
    """The station paced at T on ``lcm`` (module docstring); ``ConfigError`` naming ``--lcm-url`` when no
    command came within ``wait_s`` [s]."""
    station = RealtimeStation(config, lcm, robot, duration, mode, wall_clock, wait_s)
    freeze_startup_objects()
    log = pace(station.tick, config.T, _station_ticks(config, duration, wait_s), clock, sleep, catch_up=False)
    if not station.started:
        raise ConfigError(f"no lcmt_panda_command on PANDA_COMMAND within --wait {wait_s:g} s", source="--lcm-url")
    return write_station_files(station, log, out)


def write_controller_files(controller: RealtimeController, pace_log, out) -> dict:
    """``commands.csv`` and ``metrics.json`` (``"controller"``, and ``"stop"`` after a safety stop)."""
    metrics = controller.metrics(pace_log)
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        controller.commands.write_csv(out / "commands.csv")
        sections = {"controller": metrics}
        stop = controller.stop
        if stop is not None and controller.stop_code != END_OF_RUN:
            sections["stop"] = {"error": type(stop).__name__, "time_s": stop.time, "reason": stop.reason,
                                "detail": stop.detail, "status_age_s": stop.age_s, "message": str(stop)}
        write_metrics(out / "metrics.json", controller.config, sections)
    return metrics


def run_controller(config: ScenarioConfig, lcm, robot, design, model, duration: float, mode: str = "paper",
                   out=None, clock=time.monotonic, sleep=time.sleep, wall_clock=time.time) -> dict:
    """The controller on ``lcm`` (module docstring): returns its metrics after a clean end (the hold
    sent); raises the ``SafetyStop`` of a safety stop or ``InterruptedStop`` after Ctrl-C (files written
    first); after an exception it sends :func:`fallback_hold` and re-raises."""
    controller = RealtimeController(config, lcm, robot, design, model, duration, mode, wall_clock)
    controller.wait_for_first_status(config.hardware.first_status_timeout_s, clock)
    freeze_startup_objects()
    n_ticks = int(round((duration + config.hardware.stop_hold_s) / config.T)) + 3
    log = None
    try:
        with InterruptFlag(controller):
            log = pace(controller.tick, config.T, n_ticks, clock, sleep)
    except KeyboardInterrupt:
        raise InterruptedStop(controller.context.get_time(), "interrupted twice: the hold was cut short", 0.0)
    except Exception:
        fallback_hold(controller, sleep)
        raise
    metrics = write_controller_files(controller, log, out)
    if controller.stop_code == INTERRUPTED:
        raise controller.stop
    if controller.stop is not None and controller.stop_code != END_OF_RUN:
        raise controller.stop
    return metrics


def run_both(config: ScenarioConfig, robot, design, model, duration: float, mode: str = "paper",
             clock=time.monotonic, sleep=time.sleep, wall_clock=time.time) -> tuple:
    """Station and controller in one process on one ``memq://`` bus, paced together at T (each tick: the
    station, then the controller). Returns (station metrics, controller metrics, station, controller);
    a safety stop of the controller is raised (``SafetyStop``) with both attached (``error.sides``)."""
    lcm = DrakeLcm("memq://")
    station = RealtimeStation(config, lcm, robot, duration, mode, wall_clock, wait_s=1.0)
    controller = RealtimeController(config, lcm, robot, design, model, duration, mode, wall_clock)
    station.begin_tick()
    controller.wait_for_first_status(config.hardware.first_status_timeout_s, clock)
    freeze_startup_objects()
    running = {"controller": True}

    def step(k: int, t: float) -> bool:   # the station's status, the controller's command, the station's step
        if k > 0:
            station.begin_tick()
        if running["controller"]:
            running["controller"] = controller.tick(k, t)
        return station.end_tick(k, 0.0)

    log = pace(step, config.T, _station_ticks(config, duration, 0.0) + 200, clock, sleep)
    station_metrics, controller_metrics = station.metrics(log), controller.metrics(log)
    if controller.stop is not None and controller.stop_code != END_OF_RUN:
        error: SafetyStop = controller.stop
        error.sides = (station, controller)
        raise error
    return station_metrics, controller_metrics, station, controller


# ----------------------------------------------------------------------------------------------
# what the scripts share: the scenario, the bus, the design
# ----------------------------------------------------------------------------------------------
DEFAULT_LCM_URL = "udpm://239.255.76.67:7667?ttl=0"   # Drake's default LCM URL, ttl=0: this machine only
# the DOB design bounds [N m] when neither --design nor dob.wbar / dob.dbar is given: the Panda's calibrated
# bounds of docs/robots.md (PD calibration, seed 1, x dob.margin 1.25), which the contact tests use too
DEFAULT_BOUNDS = (8.53, 0.395)


def realtime_scenario(mode: str, config_path: str | None, duration: float) -> ScenarioConfig:
    """The Panda scenario of ``mode`` (``robot_scenario`` / ``robot_contact_scenario``) with the optional
    JSON file on top (``ConfigError`` naming the file and field)."""
    from diagrams.config import config_from_dict, read_json
    from diagrams.run.robot_run import robot_scenario
    from diagrams.wiring.robot_contact import robot_contact_scenario

    base = robot_contact_scenario("panda", duration=duration) if mode == "contact" else \
        robot_scenario("panda", duration=duration)
    if config_path is None:
        return base
    return config_from_dict(ScenarioConfig, read_json(config_path), base=base, source=config_path)


def lcm_bus(url: str) -> DrakeLcm:
    """A ``DrakeLcm`` on ``url`` (``ConfigError`` naming ``--lcm-url`` when it cannot be opened)."""
    try:
        return DrakeLcm(url)
    except RuntimeError as error:
        raise ConfigError(f"cannot open the LCM bus {url!r}: {error}", source="--lcm-url") from error


def load_design_file(path: str, model):
    """The certified design of ``path`` (a ``dob_design.json``) for ``model``, re-checked with numpy
    (``systems.design_file.load_design``); ``ConfigError`` naming the file and field otherwise."""
    from diagrams.config import read_json
    from systems.design_file import DesignFileError, load_design

    try:
        return load_design(read_json(path), model.Phi, model.Gamma)
    except DesignFileError as error:
        raise ConfigError(error.detail, source=path, field=error.field) from None


def design_with_progress(config: ScenarioConfig, robot, model, wbar: float, dbar: float, say=print,
                         every_s: float = 2.0):
    """``design_robot_controller`` at (``wbar``, ``dbar``) with a labelled progress line every ``every_s``
    [s] from a helper thread (the LMI solver runs in the calling thread) and one line when it is done."""
    import threading

    from diagrams.run.robot_run import design_robot_controller

    done, start = threading.Event(), time.perf_counter()
    label = f"controller: designing the DOB (LMI, {robot.n} joints, wbar {wbar:g}, dbar {dbar:g} N m)"

    def beat() -> None:
        while not done.wait(every_s):
            say(f"{label}: {time.perf_counter() - start:.0f} s")

    say(f"{label} ...")
    thread = threading.Thread(target=beat, daemon=True)
    thread.start()
    try:
        design = design_robot_controller(config, robot, model, wbar, dbar)
    finally:
        done.set()
        thread.join()
    say(f"controller: designed in {time.perf_counter() - start:.1f} s, certified bound {design.bound:.5g} rad")
    return design
