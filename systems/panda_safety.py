"""Safety rules at the Panda boundary (docs/hardware.md): the controller's and the driver's.

Controller side (:class:`CommandSafety`, between the joint controller and the command encoder):
every command is finite, within the URDF effort limits and changes by at most
``rate_limit_Nm_s * T`` per sample (franka_ros's example: 1 N m per 1 ms); before the first
command the previous one is the gravity torque of the measured posture (the driver holds gravity
compensation until a command arrives). A stop (``systems.panda_stops``: a status not renewed for
more than ``status_timeout_s``, measured on the controller's own clock from the arrival of its last new
``utime``; a stop requested from outside, e.g. a status the runner refused; a joint near its URDF limit;
a non-finite controller torque) latches, and from then on the command is the **hold** the driver itself
falls back to: gravity of the controller's model at the last measured q plus joint damping
(:func:`hold_torque`; damping only while the status is fresh), rate-limited like every command, for
``stop_hold_s``; then the ``publish`` output goes to 0 and the runner stops publishing, so that
drake-franka-driver's expiry hold (its own model) takes over. Never a zero full torque: commands are
full torques (``--remove_gravity_compensation``), a zero one would drop the arm until it expires.

Robot side (:class:`DriverCommandRule`, in the simulated station): drake-franka-driver in torque
mode (``franka-driver/franka_driver.cc``, ``DoTorqueControl``) uses a command only when
``control_mode_expected == 4``, it has no position entries, ``n`` finite torques and
``|now - utime| <= expire_s`` (``--expire_sec``); otherwise (also before the first command) it sends
``-kd v`` to libfranka, which adds Franka's gravity compensation: the arm gets its *own* model's gravity
plus damping (kd = :data:`DRIVER_DAMPING_NMS`, the driver's ``SetGainsForJointStiffnessErrorToTorque``).

Math in plain numpy (:func:`limit_command`, :func:`hold_torque`, :class:`JointLimits`,
:func:`command_problem`), blocks as thin wrappers.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from drake import lcmt_panda_command
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from systems.panda_lcm import TORQUE_MODE, PandaCommand, PandaStatus
from systems.panda_stops import BAD_TORQUE, JOINT_LIMIT, STALE_STATUS, STOP_REASONS  # noqa: F401 (re-exported)
from systems.panda_stops import BadStatusError, SafetyStop, StaleStatusError  # noqa: F401 (re-exported)
from systems.validation import require_nonnegative, require_positive

TORQUE_RATE_LIMIT_NM_S = 1000.0   # franka_ros example: 1 N m per 1 ms
DRIVER_EXPIRE_S = 0.05            # drake-franka-driver --expire_sec as its README runs torque mode
# drake-franka-driver's damping of its expiry hold, -kd v [N m s/rad] (franka_driver.cc,
# SetGainsForJointStiffnessErrorToTorque, from libfranka's joint_impedance_control example)
DRIVER_DAMPING_NMS = (37.5, 50.0, 37.5, 25.0, 5.0, 3.75, 2.5)
OTHER_ARM_DAMPING_NMS = 5.0       # an n != 7 arm over LCM: one damping per joint (no driver to copy)
STOP_HOLD_S = 0.03                # hardware.stop_hold_s's default


def driver_damping(n: int) -> np.ndarray:
    """(n,) [N m s/rad] the expiry hold's joint damping: the Panda driver's kd for 7 joints."""
    return np.array(DRIVER_DAMPING_NMS) if n == len(DRIVER_DAMPING_NMS) else np.full(n, OTHER_ARM_DAMPING_NMS)


def command_problem(message: lcmt_panda_command, n: int, now_s: float, expire_s: float) -> str | None:
    """Why drake-franka-driver (torque mode) would drop ``message`` at ``now_s`` [s] (None: it is used)."""
    if message.control_mode_expected != TORQUE_MODE:
        return f"control_mode_expected {message.control_mode_expected} != {TORQUE_MODE}"
    if message.num_joint_position != 0 or message.num_joint_torque != n:
        return f"num_joint_position {message.num_joint_position}, num_joint_torque {message.num_joint_torque}"
    if not np.all(np.isfinite(np.asarray(message.joint_torque, dtype=float))):
        return "non-finite torque"
    age_us = round(now_s * 1e6) - int(message.utime)   # the driver compares whole microseconds
    if abs(age_us) > round(expire_s * 1e6):
        return f"expired (age {1e-6 * age_us:.4f} s > {expire_s} s)"
    return None


def limit_command(tau: np.ndarray, previous: np.ndarray, effort: np.ndarray, max_step: float) -> np.ndarray:
    """``tau`` (n) [N m] moved at most ``max_step`` [N m] from ``previous`` and clipped to +-``effort``
    (``tau`` must be finite: a non-finite torque is replaced by the hold before it gets here)."""
    stepped = previous + np.clip(np.asarray(tau, dtype=float) - previous, -max_step, max_step)
    return np.clip(stepped, -effort, effort)


def hold_torque(gravity: np.ndarray, v: np.ndarray, damping: np.ndarray, fresh: bool) -> np.ndarray:
    """The driver's hold (n) [N m]: ``gravity`` (the model's G(q) at the last measured q) ``- damping v``,
    the damping only when the measured ``v`` is ``fresh`` (a stale v would be a constant push)."""
    gravity = np.asarray(gravity, dtype=float)
    return gravity - np.asarray(damping, dtype=float) * np.asarray(v, dtype=float) if fresh else gravity.copy()


@dataclass(frozen=True)
class JointLimits:
    """The URDF's joint limits and the stated margins: ``lower``, ``upper`` (n) [rad], ``velocity`` (n)
    [rad/s]; a stop when q is within ``margin_rad`` of a position limit or |v| > ``fraction`` x velocity."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    margin_rad: float = 0.05
    fraction: float = 0.9

    @classmethod
    def of_plant(cls, plant, margin_rad: float, fraction: float) -> "JointLimits":
        """The limits of a MultibodyPlant (its URDF's ``<limit lower upper velocity>``)."""
        return cls(np.asarray(plant.GetPositionLowerLimits(), dtype=float),
                   np.asarray(plant.GetPositionUpperLimits(), dtype=float),
                   np.asarray(plant.GetVelocityUpperLimits(), dtype=float), float(margin_rad), float(fraction))

    def problem(self, q: np.ndarray, v: np.ndarray) -> tuple[int, float] | None:
        """(index, value) of the first joint at or past its margin: index i for joint i's position
        (value q_i), n + i for its velocity (value v_i); None when every joint is inside."""
        q, v = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
        n = len(q)
        for i in range(n):
            if q[i] < self.lower[i] + self.margin_rad or q[i] > self.upper[i] - self.margin_rad:
                return i, float(q[i])
        for i in range(n):
            if abs(v[i]) > self.fraction * self.velocity[i]:
                return n + i, float(v[i])
        return None

    def describe(self, index: int, value: float) -> str:
        """The text of :meth:`problem`'s (index, value)."""
        n = len(self.lower)
        if index < n:
            return (f"joint {index + 1} at q = {value:.4f} rad, within {self.margin_rad:g} rad of its URDF limits "
                    f"[{self.lower[index]:.4f}, {self.upper[index]:.4f}] rad (hardware.position_limit_margin_rad)")
        i = index - n
        return (f"joint {i + 1} at v = {value:.4f} rad/s, above {self.fraction:g} x its URDF limit "
                f"{self.velocity[i]:.4f} rad/s (hardware.velocity_limit_fraction)")


@dataclass(frozen=True)
class HoldRule:
    """How a stop holds: ``damping`` (n) [N m s/rad] of :func:`hold_torque` for ``hold_s`` [s]."""

    damping: np.ndarray
    hold_s: float = STOP_HOLD_S


class CommandSafety(LeafSystem):
    """Inputs ``torque`` (n) [N m] (the controller's held torque), ``status`` (the latest Python
    ``lcmt_panda_status``, already accepted by ``systems.panda_status``), ``stop_request`` (1: a stop
    code of ``systems.panda_stops``, 0 = none; e.g. the runner's refusal of a status, Ctrl-C, the end of a
    run, the contact sign check); outputs ``command`` (n) [N m] (the hold once stopped; nan before the
    first status), ``publish`` (1 while a command is to be sent: from the first status to
    ``hold.hold_s`` after a stop) and ``stop`` [stopped, time [s], reason code, status age [s], joint
    index (or -1), value].

    Discrete state (updated every ``T`` s, after the status subscriber, with the controller):
    [previous command (n), hold target (n), initialised, last status utime [us], its arrival [s],
    stopped, stop time, reason, age, joint, value]. ``gravity_torque(q)`` [N m]: the model's G(q)
    (the first command's previous one and the hold); ``limits``: the joint limits checked on every status.
    """

    def __init__(self, n: int, T: float, effort: np.ndarray, status_timeout_s: float,
                 gravity_torque: Callable[[np.ndarray], np.ndarray], rate_limit_Nm_s: float = TORQUE_RATE_LIMIT_NM_S,
                 hold: HoldRule | None = None, limits: JointLimits | None = None):
        super().__init__()
        self.n, self.T = int(n), float(require_positive("T", T))
        self.effort = np.asarray(require_positive("effort", effort), dtype=float).reshape(self.n)
        self.status_timeout_s = float(require_positive("hardware.status_timeout_s", status_timeout_s))
        self.max_step = float(require_positive("rate_limit_Nm_s", rate_limit_Nm_s)) * self.T
        self.gravity_torque = gravity_torque
        self.hold = hold if hold is not None else HoldRule(driver_damping(self.n))
        require_nonnegative("hold damping", self.hold.damping)
        require_positive("hardware.stop_hold_s", self.hold.hold_s)
        self.limits = limits
        self._torque = self.DeclareVectorInputPort("torque", self.n)
        self._status = self.DeclareAbstractInputPort("status", AbstractValue.Make(PandaStatus()))
        self._request = self.DeclareVectorInputPort("stop_request", 1)
        n2 = 2 * self.n
        self._slot = {"initialised": n2, "utime": n2 + 1, "arrival": n2 + 2, "stop": n2 + 3}
        initial = np.concatenate([np.zeros(n2), [0.0, math.nan, 0.0], [0.0, math.nan, 0.0, 0.0, -1.0, 0.0]])
        self._state = self.DeclareDiscreteState(initial)
        self.DeclarePeriodicDiscreteUpdateEvent(self.T, 0.0, self._update)
        self.DeclareVectorOutputPort("command", self.n, self._calc_command,
                                     prerequisites_of_calc={self._torque.ticket(), self.xd_ticket()})
        self.DeclareVectorOutputPort("publish", 1, self._calc_publish,
                                     prerequisites_of_calc={self.xd_ticket(), self.time_ticket()})
        self.DeclareVectorOutputPort("stop", 6, self._calc_stop, prerequisites_of_calc={self.xd_ticket()})

    def status_age(self, context: Context) -> float:
        """[s] the time since the last new status arrived, at ``context``'s time (this system's context)."""
        x = context.get_discrete_state(self._state).value()
        return float(context.get_time() - x[self._slot["arrival"]])

    def _sent(self, tau: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The command sent for ``tau`` with memory ``x``: the hold once stopped or for a non-finite
        ``tau``, nan before the first status."""
        n, stop = self.n, self._slot["stop"]
        if x[self._slot["initialised"]] < 0.5:
            return np.full(n, math.nan)
        target = x[n:2 * n] if x[stop] > 0.5 or not np.all(np.isfinite(tau)) else tau
        return limit_command(target, x[:n], self.effort, self.max_step)

    def _calc_command(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._sent(self._torque.Eval(context), context.get_discrete_state(self._state).value()))

    def _calc_publish(self, context: Context, output: BasicVector) -> None:
        x, stop = context.get_discrete_state(self._state).value(), self._slot["stop"]
        holding_done = x[stop] > 0.5 and context.get_time() - x[stop + 1] >= self.hold.hold_s - 1e-9
        output.SetFromVector([1.0 if x[self._slot["initialised"]] > 0.5 and not holding_done else 0.0])

    def _calc_stop(self, context: Context, output: BasicVector) -> None:
        x = context.get_discrete_state(self._state).value()
        output.SetFromVector(x[self._slot["stop"]:])

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        n, now, slot = self.n, context.get_time(), self._slot
        x = context.get_discrete_state(self._state).value().copy()
        message = self._status.Eval(context)
        tau = self._torque.Eval(context)   # the held torque before this sample's update: the last sent
        if x[slot["initialised"]] > 0.5:
            x[:n] = self._sent(tau, x)
        # statuses arrive checked (diagrams.run.status_gate); num_joints tells the empty default message apart
        if message.utime != x[slot["utime"]] and message.num_joints == n:
            x[slot["utime"]], x[slot["arrival"]] = message.utime, now
        has_status = not math.isnan(x[slot["utime"]])
        age = round(now - x[slot["arrival"]], 6)   # [s] in whole microseconds, as LCM stamps: 0.05 s is not > 0.05 s
        if has_status and x[slot["initialised"]] < 0.5 and x[slot["stop"]] < 0.5:
            x[:n], x[slot["initialised"]] = self.gravity_torque(np.asarray(message.joint_position, dtype=float)), 1.0
        if has_status:
            q, v = (np.asarray(getattr(message, name), dtype=float) for name in ("joint_position", "joint_velocity"))
            x[n:2 * n] = hold_torque(self.gravity_torque(q), v, self.hold.damping, age <= self.status_timeout_s)
        if x[slot["stop"]] < 0.5:
            reason = self._stop_now(context, x, tau, message if has_status else None, age)
            if reason[0]:
                x[slot["stop"]:] = [1.0, now, reason[0], age, reason[1], reason[2]]
        discrete_state.set_value(self._state, x)

    def _stop_now(self, context: Context, x: np.ndarray, tau: np.ndarray, message, age: float) -> tuple:
        """(reason code, joint index, value) of a stop to latch at this sample, (0, -1, 0.0) for none:
        a requested stop, a stale status, a joint near its limit, a non-finite torque (in that order)."""
        request = int(round(float(self._request.Eval(context)[0])))
        if request:
            return request, -1, 0.0
        if age > self.status_timeout_s:
            return STALE_STATUS, -1, 0.0
        if message is not None and self.limits is not None and age == 0.0:
            problem = self.limits.problem(message.joint_position, message.joint_velocity)
            if problem is not None:
                return JOINT_LIMIT, problem[0], problem[1]
        if x[self._slot["initialised"]] > 0.5 and not np.all(np.isfinite(tau)):
            return BAD_TORQUE, -1, 0.0
        return 0, -1, 0.0

    def limit_text(self, stop: np.ndarray) -> str:
        """The detail of a joint-limit stop (``stop`` as the ``stop`` output)."""
        return "" if self.limits is None else self.limits.describe(int(stop[4]), float(stop[5]))


class StopRequests(LeafSystem):
    """``count`` inputs ``request_i`` (1: a stop code, 0 = none; an unconnected, unfixed input counts as
    0) -> output ``stop_request`` (1): the first non-zero code in input order."""

    def __init__(self, count: int):
        super().__init__()
        self._inputs = [self.DeclareVectorInputPort(f"request_{i}", 1) for i in range(int(count))]
        self.DeclareVectorOutputPort("stop_request", 1, self._calc)

    def _calc(self, context: Context, output: BasicVector) -> None:
        for port in self._inputs:
            if port.HasValue(context) and port.Eval(context)[0] != 0.0:
                output.SetFromVector(port.Eval(context))
                return
        output.SetFromVector([0.0])


class DriverCommandRule(LeafSystem):
    """The driver's use of the latest command (module docstring). Inputs ``command`` (the latest
    Python ``lcmt_panda_command``), ``torque_commanded`` (n) [N m] (``PandaCommandReceiver``),
    ``state`` [q; v] (2n); outputs ``actuation`` (n) [N m] (the command, or
    ``gravity_torque(q, t) - damping v`` when it is dropped: the robot's *own* gravity model, e.g. the
    true arm's with its payload) and ``log`` [torque as received (n), command age [s] (nan before the
    first), used (0/1), utime [us]]. ``now`` = context time + the numeric parameter ``clock_offset`` [s]
    (0 in lock-step; in real time the runner sets it to the wall clock minus the station's time)."""

    def __init__(self, n: int, gravity_torque: Callable[[np.ndarray, float], np.ndarray],
                 expire_s: float = DRIVER_EXPIRE_S, damping=None, clock_offset_s: float = 0.0):
        super().__init__()
        self.n, self.gravity_torque = int(n), gravity_torque
        self.expire_s = float(require_positive("expire_s", expire_s))
        self.damping = driver_damping(self.n) if damping is None else np.broadcast_to(
            np.asarray(damping, dtype=float), (self.n,)).copy()
        self._offset = self.DeclareNumericParameter(BasicVector([float(clock_offset_s)]))
        self._command = self.DeclareAbstractInputPort("command", AbstractValue.Make(PandaCommand()))
        self._torque = self.DeclareVectorInputPort("torque_commanded", self.n)
        self._state_in = self.DeclareVectorInputPort("state", 2 * self.n)
        self.DeclareVectorOutputPort("actuation", self.n, self._calc_actuation)
        self.DeclareVectorOutputPort("log", self.n + 3, self._calc_log)

    def set_clock_offset(self, context: Context, offset_s: float) -> None:
        """Set ``now - context time`` [s] in this system's ``context``."""
        context.get_mutable_numeric_parameter(self._offset).SetAtIndex(0, float(offset_s))

    def _now(self, context: Context) -> float:
        return context.get_time() + context.get_numeric_parameter(self._offset).GetAtIndex(0)

    def _problem(self, context: Context) -> str | None:
        message = self._command.Eval(context)
        if message.utime == 0 and message.num_joint_torque == 0:
            return "no command yet"
        return command_problem(message, self.n, self._now(context), self.expire_s)

    def _calc_actuation(self, context: Context, output: BasicVector) -> None:
        if self._problem(context) is None:
            output.SetFromVector(self._torque.Eval(context))
            return
        x = self._state_in.Eval(context)
        output.SetFromVector(self.gravity_torque(x[:self.n], context.get_time()) - self.damping * x[self.n:])

    def _calc_log(self, context: Context, output: BasicVector) -> None:
        message = self._command.Eval(context)
        received = message.num_joint_torque > 0 or message.utime != 0
        age = self._now(context) - message.utime * 1e-6 if received else math.nan
        used = 1.0 if self._problem(context) is None else 0.0
        output.SetFromVector(np.concatenate([self._torque.Eval(context), [age, used, float(message.utime)]]))
