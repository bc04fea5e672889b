"""The simulated Panda paced at real time (``scripts/panda_station.py``, docs/hardware.md "Real time").

:class:`RealtimeStation` is the station of ``diagrams.wiring.station`` (either mode; the payload fault
applied at its time) run one tick per call of :meth:`RealtimeStation.tick`, which the runner paces at T
(``diagrams.run.realtime.pace``). So that a tick costs a bounded, small time, the plant is integrated with
a fixed-step RK3 of :data:`STEP_S` = 5 ms (the lock-step's error-controlled integrator takes as many steps as a
command change needs: 250-500 ms late on this 2-core machine under load). Every tick publishes the status
stamped with the wall clock, as drake-franka-driver stamps its statuses, then waits (up to
:data:`COMMAND_WAIT` x T) for the command the controller computes from it (the first one stamped after the
status was published) and integrates [kT, (k+1)T] with
it: the command acts from the sample instant, as the lock-step and the DOB's design (a zero-order hold
without computation delay) assume. A real driver at 1 kHz applies it when it arrives, ``latency_s`` later
(logged): the design tolerates 2 ms of that and not 3 (docs/hardware.md). A command that comes later than
the wait acts from the next tick (the previous one is used meanwhile, as the driver does).

The simulation waits for the controller: until the first ``PANDA_COMMAND`` arrives the station publishes
the status of the arm at rest at q0 every T (either start order works); its clock (the disturbance d(t),
the faults' times, the driver's expiry against the wall clock) starts at that command. It ends
``duration`` [s] after it, or :data:`IDLE_EXIT_S` after the last command once the controller has gone
quiet (a clean exit after the controller's hold and the driver's expiry hold); without a command within
``wait_s`` it ends unstarted.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from drake import lcmt_panda_command
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator

from diagrams.config import ScenarioConfig
from diagrams.run.status_gate import StatusFaults
from diagrams.wiring.station import StationHandles, build_station, spoil_status
from systems.panda_lcm import COMMAND_CHANNEL, STATUS_CHANNEL, utime

# the station's fixed integration step [s] in real time: 2 RK3 steps per 10 ms tick. Stable: the fastest mode
# of the driver's hold, max eig(M^-1 kd) of the true Panda at q0, is 336 1/s, h x 336 = 1.68 < 2.51 (RK3's
# limit on the negative real axis; 10 ms diverges); contact mode's station costs 2.6 ms per tick with it
# (8.8 ms at 2 ms steps: its Python blocks run at every stage), paper mode's 0.7 ms
STEP_S = 5e-3
IDLE_EXIT_S = 1.0     # the station ends this long after the last command, once commands have started
COMMAND_WAIT = 0.75   # a tick waits up to this part of T for the command computed from its status


@dataclass
class StationRecord:
    """What a real-time station run did: ``first_command_wall`` (its wall time, or None), ``commands``
    received, ``statuses`` published, ``ticks`` simulated, ``tick_s`` (per simulated tick: its cost [s]),
    ``latency_s`` (per tick whose status was answered in time: the command's arrival after the status [s]),
    ``ended`` (why it ended)."""

    first_command_wall: float | None = None
    last_command_wall: float | None = None
    commands: int = 0
    statuses: int = 0
    ticks: int = 0
    tick_s: list = field(default_factory=list)
    latency_s: list = field(default_factory=list)
    ended: str = ""


class RealtimeStation:
    """One station for one real-time run on ``lcm`` (module docstring). ``wall_clock`` stamps statuses and
    drives the driver's expiry; ``duration`` [s] of simulated time after the first command."""

    def __init__(self, config: ScenarioConfig, lcm, robot, duration: float, mode: str = "paper",
                 wall_clock=time.time, wait_s: float = 120.0):
        self.config, self.lcm, self.duration, self.wall_clock = config, lcm, float(duration), wall_clock
        self.wait_s = float(wait_s)
        self.handles: StationHandles = build_station(config, robot, lcm, mode=mode)
        self.simulator = Simulator(self.handles.diagram)
        integrator = ResetIntegratorFromFlags(self.simulator, "runge_kutta3", STEP_S)
        integrator.set_fixed_step_mode(True)
        self.simulator.Initialize()
        self.context = self.simulator.get_context()
        self.rule_context = self.handles.rule.GetMyMutableContextFromRoot(self.context)
        self.faults = StatusFaults.of(config.faults)
        self.record = StationRecord()
        self.payload_applied = False
        self.published_wall = 0.0
        self.last_command_utime = -1
        lcm.Subscribe(COMMAND_CHANNEL, self._command_arrived)

    def _command_arrived(self, data: bytes) -> None:
        now = self.wall_clock()
        self.record.commands += 1
        self.record.last_command_wall = now
        self.last_command_utime = max(self.last_command_utime, lcmt_panda_command.decode(data).utime)
        if self.record.first_command_wall is None:
            self.record.first_command_wall = now

    @property
    def started(self) -> bool:
        return self.record.first_command_wall is not None

    def tick(self, k: int = 0, t_wall: float = 0.0) -> bool:
        """One tick (module docstring): publish the status of the state at kT, wait up to
        :data:`COMMAND_WAIT` x T for the controller's command computed from it, integrate T with it once
        the controller has started. Returns False when the run has ended."""
        self.begin_tick()
        return self.end_tick(k, COMMAND_WAIT * self.config.T)

    def begin_tick(self) -> None:
        """Take the messages waiting and publish the status of the station's state now."""
        self.lcm.HandleSubscriptions(0)
        self.published_wall = self.wall_clock()
        self._publish()

    def answered(self) -> bool:
        """Whether a command stamped after this tick's status was published has arrived (the commands are
        stamped with the wall clock when sent: one stamped earlier answers an older status)."""
        return self.last_command_utime >= utime(self.published_wall)

    def end_tick(self, k: int, wait_s: float) -> bool:
        """Wait up to ``wait_s`` [s] for the command that answers this tick's status (then take the
        messages right behind it, the tip force), integrate T once started; False when the run has ended."""
        end = time.monotonic() + wait_s
        while not self.answered() and time.monotonic() < end:
            self.lcm.HandleSubscriptions(max(1, int(1e3 * (end - time.monotonic()))))
        while self.lcm.HandleSubscriptions(0) > 0:
            pass
        if self.answered():
            self.record.latency_s.append(self.record.last_command_wall - self.published_wall)
        if self.started:
            start = time.perf_counter()
            self._advance()
            self.record.tick_s.append(time.perf_counter() - start)
        return not self._ended(k)

    def _advance(self) -> None:
        t_now = self.context.get_time()
        target = (self.record.ticks + 1) * self.config.T
        payload = self.handles.payload
        if payload is not None and not self.payload_applied and t_now >= payload[1] - 1e-9:
            self.handles.apply_payload(self.context)
            self.payload_applied = True
        self.handles.rule.set_clock_offset(self.rule_context, self.wall_clock() - t_now)
        self.simulator.AdvanceTo(target)
        self.record.ticks += 1

    def _publish(self) -> None:
        fault = self.faults.at(self.context.get_time()) if self.started else None
        if fault == "stop":
            return
        message = self.handles.status_message(self.context)
        message.utime = utime(self.wall_clock())   # the driver stamps its statuses with the wall clock
        self.lcm.Publish(STATUS_CHANNEL, spoil_status(message, fault).encode())
        self.record.statuses += 1

    def _ended(self, k: int = 0) -> bool:
        if not self.started:
            if k * self.config.T >= self.wait_s:
                self.record.ended = f"no command within {self.wait_s:g} s"
                return True
            return False
        if self.context.get_time() >= self.duration + IDLE_EXIT_S - 1e-9:
            self.record.ended = f"{self.duration:g} s after the first command"
            return True
        if self.wall_clock() - self.record.last_command_wall > IDLE_EXIT_S:
            self.record.ended = f"no command for {IDLE_EXIT_S:g} s (the controller has finished)"
            return True
        return False

    def metrics(self, pace_log) -> dict:
        """``metrics.json["station"]``: ticks, lateness of the paced ticks [ms] (the worst and the 99th
        percentile, from the first command on), the cost of a simulated tick [ms], messages, why it ended."""
        record = self.record
        lateness = np.asarray(pace_log.lateness_s, dtype=float)
        running = lateness[len(lateness) - record.ticks:] if record.ticks else np.zeros(0)
        cost = 1e3 * np.asarray(record.tick_s) if record.tick_s else np.zeros(1)
        latency = np.asarray(record.latency_s, dtype=float)
        return {"ticks_paced": int(pace_log.ticks), "ticks_simulated": int(record.ticks),
                "simulated_s": float(self.context.get_time()),
                "worst_lateness_ms": float(1e3 * np.max(running)) if len(running) else None,
                "p99_lateness_ms": float(1e3 * np.percentile(running, 99)) if len(running) else None,
                "tick_cost_ms_median": float(np.median(cost)), "tick_cost_ms_max": float(np.max(cost)),
                "command_latency_ms_median": float(1e3 * np.median(latency)) if len(latency) else None,
                "command_latency_ms_max": float(1e3 * np.max(latency)) if len(latency) else None,
                "ticks_not_answered_in_time": int(record.ticks - len(latency)),
                "regrids": int(pace_log.regrids),
                "commands_received": int(record.commands), "statuses_published": int(record.statuses),
                "integrator": f"runge_kutta3, fixed step {STEP_S:g} s", "ended": record.ended}
