"""Safety rules at the Panda boundary (docs/hardware.md): the controller's and the driver's.

Controller side (:class:`CommandSafety`, between the joint controller and the command encoder):
every command is finite, within the URDF effort limits and changes by at most
``rate_limit_Nm_s * T`` per sample (franka_ros's example: 1 N m per 1 ms); before the first
command the previous one is the gravity torque of the measured posture (the driver holds gravity
compensation until a command arrives). A status not renewed for more than ``status_timeout_s``
(measured on the controller's own clock from the arrival of its last new ``utime``), a non-finite
status field or a non-finite controller torque latches a stop: zero commands from that sample on,
and :class:`StaleStatusError` raised by the runner once the zero command has been sent.

Robot side (:class:`DriverCommandRule`, in the simulated station): drake-franka-driver in torque
mode uses a command only when ``control_mode_expected == 4``, it has no position entries, ``n``
finite torques and ``|now - utime| <= expire_s``; otherwise the robot holds gravity compensation
(its own model) plus joint damping.

Math in plain numpy (:func:`limit_command`, :func:`status_problem`, :func:`command_problem`),
blocks as thin wrappers.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np
from drake import lcmt_panda_command, lcmt_panda_status
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from systems.panda_lcm import TORQUE_MODE, PandaCommand, PandaStatus
from systems.validation import require_positive

TORQUE_RATE_LIMIT_NM_S = 1000.0   # franka_ros example: 1 N m per 1 ms
DRIVER_EXPIRE_S = 0.05            # drake-franka-driver --expire_sec as usually run
DRIVER_DAMPING_NMS = 5.0          # the station's hold: -D v on top of gravity compensation [N m s/rad]
STATUS_FIELDS = ("joint_position", "joint_velocity", "joint_torque", "joint_torque_external")
STOP_REASONS = {1: "status older than hardware.status_timeout_s", 2: "non-finite status field",
                3: "non-finite controller torque"}


class StaleStatusError(RuntimeError):
    """The controller stopped (zero commands sent): ``time`` [s] of the stop, ``reason`` (text),
    ``age_s`` the status age [s] at the stop."""

    def __init__(self, time: float, reason: str, age_s: float):
        super().__init__(f"StaleStatusError at t = {time:.3f} s: {reason} (status age {age_s:.3f} s)")
        self.time, self.reason, self.age_s = float(time), str(reason), float(age_s)


def status_problem(message: lcmt_panda_status, n: int) -> str | None:
    """The first problem of a status message: a field of the wrong size or not finite (None: fine)."""
    for name in STATUS_FIELDS:
        values = np.asarray(getattr(message, name), dtype=float)
        if values.shape != (n,):
            return f"{name} has {values.size} entries, expected {n}"
        if not np.all(np.isfinite(values)):
            return f"{name} is not finite ({values.tolist()})"
    return None


def command_problem(message: lcmt_panda_command, n: int, now_s: float, expire_s: float) -> str | None:
    """Why drake-franka-driver (torque mode) would drop ``message`` at ``now_s`` [s] (None: it is used)."""
    if message.control_mode_expected != TORQUE_MODE:
        return f"control_mode_expected {message.control_mode_expected} != {TORQUE_MODE}"
    if message.num_joint_position != 0 or message.num_joint_torque != n:
        return f"num_joint_position {message.num_joint_position}, num_joint_torque {message.num_joint_torque}"
    if not np.all(np.isfinite(np.asarray(message.joint_torque, dtype=float))):
        return "non-finite torque"
    if abs(now_s - message.utime * 1e-6) > expire_s:
        return f"expired (age {now_s - message.utime * 1e-6:.4f} s > {expire_s} s)"
    return None


def limit_command(tau: np.ndarray, previous: np.ndarray, effort: np.ndarray, max_step: float) -> np.ndarray:
    """``tau`` (n) [N m] moved at most ``max_step`` [N m] from ``previous`` and clipped to +-``effort``;
    zeros when ``tau`` is not finite."""
    tau = np.asarray(tau, dtype=float)
    if not np.all(np.isfinite(tau)):
        return np.zeros_like(tau)
    stepped = previous + np.clip(tau - previous, -max_step, max_step)
    return np.clip(stepped, -effort, effort)


class CommandSafety(LeafSystem):
    """Inputs ``torque`` (n) [N m] (the controller's held torque), ``status`` (the latest Python
    ``lcmt_panda_status``); outputs ``command`` (n) [N m] (zero once stopped) and ``stop``
    [stopped, time [s], reason code (``STOP_REASONS``), status age [s]].

    Discrete state (updated every ``T`` s, after the status subscriber, with the controller):
    [previous command (n), initialised, last status utime [us], its arrival [s], stopped, stop time,
    reason, age]. ``gravity_torque(q)`` [N m]: the previous command before the first one.
    """

    def __init__(self, n: int, T: float, effort: np.ndarray, status_timeout_s: float,
                 gravity_torque: Callable[[np.ndarray], np.ndarray], rate_limit_Nm_s: float = TORQUE_RATE_LIMIT_NM_S):
        super().__init__()
        self.n, self.T = int(n), float(require_positive("T", T))
        self.effort = np.asarray(require_positive("effort", effort), dtype=float).reshape(self.n)
        self.status_timeout_s = float(require_positive("hardware.status_timeout_s", status_timeout_s))
        self.max_step = float(require_positive("rate_limit_Nm_s", rate_limit_Nm_s)) * self.T
        self.gravity_torque = gravity_torque
        self._torque = self.DeclareVectorInputPort("torque", self.n)
        self._status = self.DeclareAbstractInputPort("status", AbstractValue.Make(PandaStatus()))
        initial = np.concatenate([np.zeros(self.n), [0.0, math.nan, 0.0, 0.0, math.nan, 0.0, 0.0]])
        self._state = self.DeclareDiscreteState(initial)
        self.DeclarePeriodicDiscreteUpdateEvent(self.T, 0.0, self._update)
        self.DeclareVectorOutputPort("command", self.n, self._calc_command,
                                     prerequisites_of_calc={self._torque.ticket(), self.xd_ticket()})
        self.DeclareVectorOutputPort("stop", 4, self._calc_stop, prerequisites_of_calc={self.xd_ticket()})

    def status_age(self, context: Context) -> float:
        """[s] the time since the last new status arrived, at ``context``'s time (this system's context)."""
        x = context.get_discrete_state(self._state).value()
        return float(context.get_time() - x[self.n + 2])

    def _sent(self, tau: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The command sent for ``tau`` with memory ``x`` (zeros once stopped or uninitialised)."""
        if x[self.n + 3] > 0.5 or x[self.n] < 0.5:
            return np.zeros(self.n)
        return limit_command(tau, x[:self.n], self.effort, self.max_step)

    def _calc_command(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._sent(self._torque.Eval(context), context.get_discrete_state(self._state).value()))

    def _calc_stop(self, context: Context, output: BasicVector) -> None:
        x = context.get_discrete_state(self._state).value()
        output.SetFromVector(x[self.n + 3:])

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        n, now = self.n, context.get_time()
        x = context.get_discrete_state(self._state).value().copy()
        message = self._status.Eval(context)
        tau = self._torque.Eval(context)   # the held torque before this sample's update: the last sent
        if x[n] > 0.5:
            x[:n] = self._sent(tau, x)
        if message.utime != x[n + 1] and message.num_joints == n:
            x[n + 1], x[n + 2] = message.utime, now
        age = round(now - x[n + 2], 6)   # [s] in whole microseconds, as LCM stamps: 0.05 s is not > 0.05 s
        if x[n] < 0.5 and x[n + 3] < 0.5 and not math.isnan(x[n + 1]) and status_problem(message, n) is None:
            x[:n], x[n] = self.gravity_torque(np.asarray(message.joint_position, dtype=float)), 1.0
        reason = 0
        if status_problem(message, n) is not None and not math.isnan(x[n + 1]):
            reason = 2
        elif age > self.status_timeout_s:
            reason = 1
        elif x[n] > 0.5 and not np.all(np.isfinite(tau)):
            reason = 3
        if reason and x[n + 3] < 0.5:
            x[n + 3:] = [1.0, now, reason, age]
        discrete_state.set_value(self._state, x)


class DriverCommandRule(LeafSystem):
    """The driver's use of the latest command (module docstring). Inputs ``command`` (the latest
    Python ``lcmt_panda_command``), ``torque_commanded`` (n) [N m] (``PandaCommandReceiver``),
    ``state`` [q; v] (2n); outputs ``actuation`` (n) [N m] (the command, or
    ``gravity_torque(q) - damping v`` when it is dropped) and ``log`` [torque as received (n),
    command age [s] (nan before the first), used (0/1), utime [us]]. ``now`` = context time +
    ``clock_offset_s``."""

    def __init__(self, n: int, gravity_torque: Callable[[np.ndarray], np.ndarray], expire_s: float = DRIVER_EXPIRE_S,
                 damping: float = DRIVER_DAMPING_NMS, clock_offset_s: float = 0.0):
        super().__init__()
        self.n, self.gravity_torque = int(n), gravity_torque
        self.expire_s = float(require_positive("expire_s", expire_s))
        self.damping, self.clock_offset_s = float(damping), float(clock_offset_s)
        self._command = self.DeclareAbstractInputPort("command", AbstractValue.Make(PandaCommand()))
        self._torque = self.DeclareVectorInputPort("torque_commanded", self.n)
        self._state_in = self.DeclareVectorInputPort("state", 2 * self.n)
        self.DeclareVectorOutputPort("actuation", self.n, self._calc_actuation)
        self.DeclareVectorOutputPort("log", self.n + 3, self._calc_log)

    def _problem(self, context: Context) -> str | None:
        message = self._command.Eval(context)
        if message.utime == 0 and message.num_joint_torque == 0:
            return "no command yet"
        return command_problem(message, self.n, context.get_time() + self.clock_offset_s, self.expire_s)

    def _calc_actuation(self, context: Context, output: BasicVector) -> None:
        if self._problem(context) is None:
            output.SetFromVector(self._torque.Eval(context))
            return
        x = self._state_in.Eval(context)
        output.SetFromVector(self.gravity_torque(x[:self.n]) - self.damping * x[self.n:])

    def _calc_log(self, context: Context, output: BasicVector) -> None:
        message = self._command.Eval(context)
        received = message.num_joint_torque > 0 or message.utime != 0
        age = context.get_time() + self.clock_offset_s - message.utime * 1e-6 if received else math.nan
        used = 1.0 if self._problem(context) is None else 0.0
        output.SetFromVector(np.concatenate([self._torque.Eval(context), [age, used, float(message.utime)]]))
