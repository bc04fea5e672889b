"""Why a controller on the Panda boundary stopped: reason codes and the documented errors (docs/hardware.md).

Every stop goes the same way: the controller sends the driver's own hold (gravity of its model at the
last measured q plus joint damping, ``systems.panda_safety.hold_torque``) for ``hardware.stop_hold_s``,
then stops publishing so that drake-franka-driver's expiry hold takes over; the runner raises one of
these errors (a script exits with status 2 and writes ``metrics.json``):

=====  =========================  =====================================================================
code   error                      cause
=====  =========================  =====================================================================
1      :class:`StaleStatusError`  no new status for more than ``hardware.status_timeout_s``
2      :class:`BadStatusError`    a status the controller cannot use (non-finite field, wrong
                                  ``num_joints``, ``utime`` going backwards), caught before any block
3      :class:`TorqueError`       the joint controller's torque is not finite
4      :class:`JointLimitError`   q within ``hardware.position_limit_margin_rad`` of a URDF position
                                  limit, or |v| above ``hardware.velocity_limit_fraction`` of its limit
5      :class:`ForceSignError`    contact mode: the force read from the status does not oppose the
                                  penetration during the start-up check
6      :class:`InterruptedStop`   Ctrl-C (real time)
7      (none)                     the end of a real-time run: the hold, then a clean exit
=====  =========================  =====================================================================
"""
from __future__ import annotations

STALE_STATUS, BAD_STATUS, BAD_TORQUE, JOINT_LIMIT, FORCE_SIGN, INTERRUPTED, END_OF_RUN = range(1, 8)
STOP_REASONS = {STALE_STATUS: "status older than hardware.status_timeout_s",
                BAD_STATUS: "a status the controller cannot use",
                BAD_TORQUE: "non-finite controller torque",
                JOINT_LIMIT: "a joint near its URDF limit",
                FORCE_SIGN: "the measured force does not oppose the penetration",
                INTERRUPTED: "interrupted",
                END_OF_RUN: "end of run"}


class SafetyStop(RuntimeError):
    """The controller stopped and held the arm. ``time`` [s] of the stop (controller clock), ``reason``
    (text), ``age_s`` the status age [s] at the stop, ``detail`` (what exactly: the field, the joint)."""

    code = 0

    def __init__(self, time: float, reason: str, age_s: float, detail: str = ""):
        self.time, self.reason, self.age_s, self.detail = float(time), str(reason), float(age_s), str(detail)
        text = f"{type(self).__name__} at t = {self.time:.3f} s: {self.reason}"
        text += f": {self.detail}" if self.detail else ""
        super().__init__(text + f" (status age {self.age_s:.3f} s)")


class StaleStatusError(SafetyStop):
    """No new status for longer than ``hardware.status_timeout_s``."""

    code = STALE_STATUS


class BadStatusError(SafetyStop):
    """A status the controller cannot use; ``detail`` names the field."""

    code = BAD_STATUS


class TorqueError(SafetyStop):
    """The joint controller's torque is not finite."""

    code = BAD_TORQUE


class JointLimitError(SafetyStop):
    """A joint came within the stated margin of its URDF position or velocity limit; ``detail`` names it."""

    code = JOINT_LIMIT


class ForceSignError(SafetyStop):
    """Contact mode: the force read from ``joint_torque_external`` pushes along the penetration (or no
    force opposing it was seen) during the start-up check; ``detail`` gives the slopes per axis."""

    code = FORCE_SIGN


class InterruptedStop(SafetyStop):
    """Ctrl-C: the hold was sent, then the controller ended."""

    code = INTERRUPTED


ERRORS = {cls.code: cls for cls in (StaleStatusError, BadStatusError, TorqueError, JointLimitError, ForceSignError,
                                    InterruptedStop)}


def stop_error(code: int, time: float, age_s: float, detail: str = "") -> SafetyStop:
    """The error of stop ``code`` (:data:`STOP_REASONS`) at ``time`` [s]."""
    cls = ERRORS.get(int(code), SafetyStop)
    return cls(time, STOP_REASONS.get(int(code), "stop"), age_s, detail)
