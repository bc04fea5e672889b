"""The DOB controller paced at real time (``scripts/panda_controller.py``, docs/hardware.md "Real time").

:class:`RealtimeController` runs the controller diagram of ``diagrams.wiring.lcm_controller`` (or its
contact mode) one tick per call of :meth:`RealtimeController.tick`, paced at T by the runner. Per tick:
the ``StatusGate`` takes the statuses from the robot's bus (waiting up to T for a new one, so that the
tick computes from a fresh status; a refused one requests the stop ``BAD_STATUS``), the diagram advances to t = k T (its own clock: the learner's sample index is k), and
while ``CommandSafety`` says so the command is published **stamped with the wall clock read when it is
published** (drake-franka-driver drops a command whose ``utime`` is more than ``--expire_sec`` from its
wall clock); each stamp and the wall clock right after the publish are logged (``commands.csv``).

Every way out goes through the hold (``systems.panda_safety``): the end of the run (``END_OF_RUN``),
Ctrl-C (``INTERRUPTED``, a signal handler sets a flag the next tick reads; a second Ctrl-C aborts the
hold), a safety stop; the controller sends the driver's hold for ``hardware.stop_hold_s`` and then stops
publishing. An exception inside the diagram cannot use its hold: :func:`fallback_hold` sends the same hold
(``hold_torque`` of the last accepted status, rate-limited from the last command) from outside.
"""
from __future__ import annotations

import csv
import gc
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator

from diagrams.config import ConfigError, ScenarioConfig
from diagrams.run.lockstep import stop_detail
from diagrams.run.realtime import start_problem
from diagrams.run.status_gate import StatusGate
from diagrams.wiring.lcm_contact_controller import build_lcm_contact_controller
from diagrams.wiring.lcm_controller import build_lcm_controller
from systems.panda_lcm import COMMAND_CHANNEL, STATUS_CHANNEL, TIP_FORCE_CHANNEL, ForceTorque, torque_command, utime
from systems.panda_safety import TORQUE_RATE_LIMIT_NM_S, driver_damping, hold_torque, limit_command
from systems.panda_stops import BAD_STATUS, END_OF_RUN, INTERRUPTED, SafetyStop, stop_error


@dataclass
class CommandLog:
    """Per published command: tick k, controller time [s], ``utime`` [us] (the wall clock read just before
    publishing), the wall clock just after ``Publish`` returned [us], the torque (n) [N m]."""

    k: list = field(default_factory=list)
    t: list = field(default_factory=list)
    utime: list = field(default_factory=list)
    after_us: list = field(default_factory=list)
    torque: list = field(default_factory=list)

    def delays_ms(self) -> np.ndarray:
        """(wall clock after publishing - utime) per command [ms]."""
        return 1e-3 * (np.asarray(self.after_us, dtype=float) - np.asarray(self.utime, dtype=float))

    def write_csv(self, path) -> Path:
        path = Path(path)
        n = len(self.torque[0]) if self.torque else 0
        with open(path, "w", newline="", encoding="utf-8") as handle:
            writer = csv.writer(handle)
            writer.writerow(["k", "t", "utime_us", "wall_after_publish_us", "publish_delay_ms"]
                            + [f"tau{i + 1}" for i in range(n)])
            for row, delay in zip(zip(self.k, self.t, self.utime, self.after_us, self.torque), self.delays_ms()):
                k, t, stamp, after, tau = row
                writer.writerow([k, f"{t:.6f}", stamp, after, f"{delay:.4f}"] + [f"{v:.10g}" for v in tau])
        return path


class RealtimeController:
    """One real-time run of the DOB controller of ``design`` on ``lcm`` (module docstring), ``mode``
    ``"paper"`` or ``"contact"``, ``duration`` [s] of control before the end-of-run hold."""

    def __init__(self, config: ScenarioConfig, lcm, robot, design, model, duration: float, mode: str = "paper",
                 wall_clock=time.time):
        self.config, self.lcm, self.robot, self.model = config, lcm, robot, model
        self.duration, self.mode, self.wall_clock = float(duration), mode, wall_clock
        status_lcm = DrakeLcm("memq://")
        if mode == "contact":
            self.handles = build_lcm_contact_controller(config, robot, design, model, "dob", lcm, status_lcm=status_lcm)
        else:
            self.handles = build_lcm_controller(config, robot, design, model, "dob", lcm, include_lqr=False,
                                                status_lcm=status_lcm)
        self.gate = StatusGate(lcm, status_lcm, robot.n)
        self.simulator = Simulator(self.handles.diagram)
        self.context = self.simulator.get_context()
        self.commands = CommandLog()
        self.max_status_age_s, self.requested, self.interrupted = 0.0, 0, False
        self.stop: SafetyStop | None = None
        self.stop_code = 0
        self.last_sent: np.ndarray | None = None

    def wait_for_first_status(self, timeout_s: float, clock=time.monotonic) -> None:
        """Wait up to ``timeout_s`` for a usable first status; refuse to start (``ConfigError``: one
        ``error:`` line, exit 2) when none comes, it is refused, or q is far from q0; then initialise."""
        end = clock() + float(timeout_s)
        while self.gate.last_status is None and self.gate.problem is None and clock() < end:
            self.gate.pump(10)
        if self.gate.problem is not None:
            raise ConfigError(f"status: {self.gate.problem}", source=STATUS_CHANNEL)
        if self.gate.last_status is None:
            raise ConfigError(f"no lcmt_panda_status on {STATUS_CHANNEL} within hardware.first_status_timeout_s = "
                              f"{float(timeout_s):g} s", source="--lcm-url")
        problem = start_problem(self.gate.last_status, self.robot.q0, self.config.hardware.q0_tolerance_rad)
        if problem is not None:
            raise ConfigError(problem, source=STATUS_CHANNEL)
        self.handles.take_status(self.context)
        self.simulator.Initialize()

    def tick(self, k: int, t: float) -> bool:
        """One controller tick at t [s] (module docstring); False once stopped and its hold is sent."""
        self._wait_for_status(self.config.T)
        code = (BAD_STATUS if self.gate.problem is not None else INTERRUPTED if self.interrupted
                else END_OF_RUN if t >= self.duration - 1e-9 else 0)
        if code and not self.requested:
            self.handles.request_stop(self.context, code)
            self.requested = code
        self.simulator.AdvanceTo(t)
        self.simulator.AdvancePendingEvents()
        if self.handles.publishing(self.context):
            self._publish(k, t)
        stop = self.handles.stop(self.context)
        if stop[0] > 0.5 and self.stop_code == 0:
            self.stop_code = int(stop[2])
            detail = stop_detail(self.handles, self.context, stop, self.gate, self.config.hardware.status_timeout_s)
            self.stop = stop_error(self.stop_code, float(stop[1]), float(stop[3]), detail)
        age = float(stop[3]) if stop[0] > 0.5 else self.handles.safety.status_age(
            self.handles.safety.GetMyContextFromRoot(self.context))
        self.max_status_age_s = max(self.max_status_age_s, age)
        return not (stop[0] > 0.5 and not self.handles.publishing(self.context))

    def _wait_for_status(self, timeout_s: float) -> None:
        """Take the statuses waiting; when none is new, wait up to ``timeout_s`` for the next one (the
        tick computes from the newest status: a driver at 1 kHz has one within 1 ms, the station at its
        tick; the status age rule then counts ticks without one)."""
        before = self.gate.accepted + self.gate.refused
        self.gate.pump()
        end = time.monotonic() + timeout_s
        while self.gate.accepted + self.gate.refused == before and time.monotonic() < end:
            self.gate.pump(max(1, int(1e3 * (end - time.monotonic()))))

    def _publish(self, k: int, t: float) -> None:
        tau = self.handles.command(self.context)
        collecting = gc.isenabled()
        gc.disable()   # no garbage collection between the stamp and the send (a young-generation pass: ms)
        try:
            message = torque_command(tau, self.wall_clock())   # stamped when it is published
            self.lcm.Publish(COMMAND_CHANNEL, message.encode())
            after = utime(self.wall_clock())
        finally:
            if collecting:
                gc.enable()
        if self.handles.tip_force is not None:
            fe = self.handles.tip_force.Eval(self.handles.tip_force.get_system().GetMyContextFromRoot(self.context))
            force = ForceTorque()
            force.timestamp = message.utime
            force.fx, force.fy, force.fz = (float(v) for v in fe)
            self.lcm.Publish(TIP_FORCE_CHANNEL, force.encode())
        self.last_sent = np.asarray(tau, dtype=float).copy()
        log = self.commands
        log.k.append(int(k))
        log.t.append(float(t))
        log.utime.append(int(message.utime))
        log.after_us.append(int(after))
        log.torque.append(self.last_sent.tolist())

    def metrics(self, pace_log) -> dict:
        """``metrics.json["controller"]``: ticks, lateness [ms], the largest status age [s], the statuses
        accepted and refused, the commands and their stamps against the wall clock at publishing [ms]."""
        lateness = 1e3 * np.asarray(pace_log.lateness_s, dtype=float) if pace_log.lateness_s else np.zeros(1)
        delays = self.commands.delays_ms()
        return {"mode": self.mode, "ticks": int(pace_log.ticks), "worst_lateness_ms": float(np.max(lateness)),
                "p99_lateness_ms": float(np.percentile(lateness, 99)), "max_status_age_s": float(self.max_status_age_s),
                "statuses_accepted": int(self.gate.accepted), "statuses_refused": int(self.gate.refused),
                "commands": len(self.commands.utime),
                "max_stamp_to_publish_ms": float(np.max(np.abs(delays))) if len(delays) else None,
                "median_stamp_to_publish_ms": float(np.median(delays)) if len(delays) else None,
                "ended_with": ("end of run" if self.stop_code == END_OF_RUN else
                               type(self.stop).__name__ if self.stop is not None else None),
                "stop_code": int(self.stop_code)}


def fallback_hold(controller: RealtimeController, sleep=time.sleep) -> int:
    """The hold sent from outside the diagram (after an exception in it): for ``hardware.stop_hold_s``,
    every T, ``hold_torque`` of the last accepted status (damping while a new one arrives), rate-limited
    from the last command sent; then nothing. Returns the number of commands sent (0 without a status)."""
    config, model = controller.config, controller.model
    status = controller.gate.last_status
    if status is None or controller.last_sent is None:
        return 0
    previous, sent, last_utime = controller.last_sent, 0, None
    damping = driver_damping(controller.robot.n)
    for _ in range(max(1, int(round(config.hardware.stop_hold_s / config.T)))):
        controller.gate.pump()
        status = controller.gate.last_status
        q, v = (np.asarray(getattr(status, name), dtype=float) for name in ("joint_position", "joint_velocity"))
        hold = hold_torque(model.gravity_torque(q), v, damping, fresh=status.utime != last_utime)
        last_utime = status.utime
        previous = limit_command(hold, previous, controller.robot.tau_limits, TORQUE_RATE_LIMIT_NM_S * config.T)
        controller.lcm.Publish(COMMAND_CHANNEL, torque_command(previous, controller.wall_clock()).encode())
        sent += 1
        sleep(config.T)
    return sent


class InterruptFlag:
    """Ctrl-C sets ``controller.interrupted`` (the next tick requests the hold); a second Ctrl-C raises
    ``KeyboardInterrupt``. A context manager installing the handler in the main thread only."""

    def __init__(self, controller: RealtimeController):
        self.controller, self.previous = controller, None

    def _handler(self, signum, frame) -> None:
        if self.controller.interrupted:
            raise KeyboardInterrupt
        self.controller.interrupted = True

    def __enter__(self):
        try:
            self.previous = signal.signal(signal.SIGINT, self._handler)
        except ValueError:   # not the main thread: Ctrl-C stays the default
            self.previous = None
        return self

    def __exit__(self, *exc) -> None:
        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)
