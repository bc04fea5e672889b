"""Which ``lcmt_panda_status`` a controller can use (docs/hardware.md, "Statuses the controller cannot use").

Drake's blocks trust their input: ``PandaStatusReceiver`` aborts on a ``num_joints`` other than its own
and a NaN joint position fails ``MultibodyPlant.SetPositions`` inside the controller's diagram, both
with an exception that ends the process before any safety rule acts. So every status is checked here
*before* any value reaches a Drake system (``diagrams.run.status_gate.StatusGate`` forwards only the
statuses this module accepts): the bytes decode, ``num_joints`` is the robot's, every array has that
many entries, every floating-point field is finite (``lcmt_panda_status.lcm``: utime, num_joints, the
eight joint arrays, control_command_success_rate, robot_mode, robot_utime, control_mode) and ``utime``
does not go backwards (a repeated ``utime`` is an old status, not a bad one).
"""
from __future__ import annotations

import math

import numpy as np
from drake import lcmt_panda_status

JOINT_FIELDS = ("joint_position", "joint_position_desired", "joint_velocity", "joint_velocity_desired",
                "joint_acceleration_desired", "joint_torque", "joint_torque_desired", "joint_torque_external")


def decode_status(data: bytes) -> tuple[lcmt_panda_status | None, str | None]:
    """(message, None) or (None, the problem) for the bytes of one ``PANDA_STATUS`` message."""
    try:
        return lcmt_panda_status.decode(data), None
    except Exception as error:   # lcm-gen raises ValueError (fingerprint) or struct.error (short data)
        return None, f"message: cannot decode an lcmt_panda_status ({type(error).__name__}: {error})"


def status_problem(message: lcmt_panda_status, n: int, previous_utime: int | None = None) -> str | None:
    """The first reason ``message`` cannot be used by an ``n``-joint controller (None: it can), naming
    the field: ``num_joints``, a joint array's size or first non-finite entry,
    ``control_command_success_rate``, or ``utime`` below ``previous_utime`` (the last accepted one)."""
    if message.num_joints != n:
        return f"num_joints is {message.num_joints}, expected {n}"
    arrays = [getattr(message, name) for name in JOINT_FIELDS]
    for name, values in zip(JOINT_FIELDS, arrays):
        if len(values) != n:
            return f"{name} has {len(values)} entries, expected {n}"
    table = np.array(arrays, dtype=float)   # one check for every entry; the field named only on a failure
    if not np.all(np.isfinite(table)):
        row, column = (int(i[0]) for i in np.nonzero(~np.isfinite(table)))
        return f"{JOINT_FIELDS[row]}[{column}] is {float(table[row, column])!r}, expected a finite number"
    if not math.isfinite(float(message.control_command_success_rate)):
        return f"control_command_success_rate is {message.control_command_success_rate!r}, expected a finite number"
    if previous_utime is not None and message.utime < previous_utime:
        return f"utime went backwards: {message.utime} after {previous_utime} [us]"
    return None
