"""Python-side LCM messages of the Panda boundary (docs/hardware.md).

``PandaCommandSender`` stamps ``utime`` with the *context* time and its C++ message is not readable
from Python, so a real-time controller (context time from 0, stamps from the wall clock read when the
command is published: ``diagrams.run.realtime_controller``) cannot use it: the torque command is encoded
here (:func:`torque_command`; :class:`TorqueCommandEncoder` in lock-step, stamped with the context time;
the same wire bytes as the sender in torque mode at the same stamp, ``tests/test_lcm_safety.py``) and
decoded on the robot side by Drake's ``PandaCommandReceiver``. The tip force of the paper's virtual environment travels on a
simulation-only channel (``lcmt_force_torque``): on a robot the environment itself applies it.

Blocks: :class:`TorqueCommandEncoder` (torque (n) -> ``lcmt_panda_command``),
:class:`TipForceEncoder` (fe (3) -> ``lcmt_force_torque``), :class:`TipForceDecoder` (the reverse),
:class:`ExternalTorqueForce` (contact mode, controller side: the status's ``joint_torque_external``
-> the force at the contact frame, pinv(J(q)^T) tau_ext on the nominal model).
"""
from __future__ import annotations

import numpy as np
from drake import lcmt_force_torque, lcmt_panda_command, lcmt_panda_status
from pydrake.common.value import AbstractValue
from pydrake.manipulation import PandaControlMode
from pydrake.systems.framework import Context, LeafSystem

from systems.contact_learning import AXIS_NAMES
from systems.contact_medium import FrameKinematics, axis_indices
from systems.force_estimate import frame_force
from systems.validation import require_finite

COMMAND_CHANNEL = "PANDA_COMMAND"
STATUS_CHANNEL = "PANDA_STATUS"
TIP_FORCE_CHANNEL = "PANDA_SIM_TIP_FORCE"   # simulation only: the virtual environment's force
TORQUE_MODE = int(PandaControlMode.kTorque)   # 4, drake-franka-driver's control_mode_expected


def frozen_message_type(lcm_type: type) -> type:
    """A subclass of the lcm-gen class ``lcm_type`` whose instances deep-copy as themselves.

    Drake keeps a Python message in a ``Value[object]`` and copies it (``copy.deepcopy``, ~0.3 ms
    for a Panda status) whenever a context's abstract state or an output is copied; ours are never
    changed after they are made (decoded or encoded anew each time), so sharing them is safe. Same
    fields, same ``encode`` bytes (the fingerprint is the base class's)."""
    def decode(data):
        message = lcm_type.decode(data)
        message.__class__ = frozen
        return message

    frozen = type(f"frozen_{lcm_type.__name__}", (lcm_type,), {
        "__slots__": (), "__deepcopy__": lambda self, memo: self, "__copy__": lambda self: self,
        "decode": staticmethod(decode)})
    return frozen


PandaCommand = frozen_message_type(lcmt_panda_command)
PandaStatus = frozen_message_type(lcmt_panda_status)
ForceTorque = frozen_message_type(lcmt_force_torque)


def utime(seconds: float) -> int:
    """A time [s] as an LCM ``utime`` [us] (rounded to the microsecond)."""
    return int(round(float(seconds) * 1e6))


def torque_command(tau: np.ndarray, stamp_s: float) -> PandaCommand:
    """The torque-mode ``lcmt_panda_command`` of drake-franka-driver: ``control_mode_expected`` 4,
    no position or velocity entries, ``tau`` (n) [N m], ``utime`` from ``stamp_s`` [s]."""
    message = PandaCommand()
    message.utime = utime(stamp_s)
    message.control_mode_expected = TORQUE_MODE
    message.num_joint_position = 0
    message.joint_position = []
    message.num_joint_velocity = 0
    message.joint_velocity = []
    message.num_joint_torque = len(tau)
    message.joint_torque = [float(v) for v in tau]
    return message


class TorqueCommandEncoder(LeafSystem):
    """Input ``torque`` (n) [N m]; output ``lcmt_panda_command`` (Python message) stamped with
    ``context time + clock_offset_s`` [s] (the lock-step's clock; a real-time controller stamps each
    command with the wall clock when it publishes it instead)."""

    def __init__(self, n: int, clock_offset_s: float = 0.0):
        super().__init__()
        self.n = int(n)
        self.clock_offset_s = float(require_finite("clock_offset_s", clock_offset_s))
        self._torque = self.DeclareVectorInputPort("torque", self.n)
        self.DeclareAbstractOutputPort("lcmt_panda_command", lambda: AbstractValue.Make(PandaCommand()),
                                       self._calc)

    def _calc(self, context: Context, output) -> None:
        output.set_value(torque_command(self._torque.Eval(context), context.get_time() + self.clock_offset_s))


class TipForceEncoder(LeafSystem):
    """Input ``force`` fe (3) [N] (world); output ``lcmt_force_torque`` (torques 0), stamped [us]."""

    def __init__(self, clock_offset_s: float = 0.0):
        super().__init__()
        self.clock_offset_s = float(clock_offset_s)
        self._force = self.DeclareVectorInputPort("force", 3)
        self.DeclareAbstractOutputPort("lcmt_force_torque", lambda: AbstractValue.Make(ForceTorque()), self._calc)

    def _calc(self, context: Context, output) -> None:
        fx, fy, fz = (float(v) for v in self._force.Eval(context))
        message = ForceTorque()
        message.timestamp = utime(context.get_time() + self.clock_offset_s)
        message.fx, message.fy, message.fz = fx, fy, fz
        output.set_value(message)


class TipForceDecoder(LeafSystem):
    """Input ``lcmt_force_torque`` (the latest message; zeros before the first); output ``force``
    (3) [N]. A non-finite force is kept (the plant's integrator then fails and names it)."""

    def __init__(self):
        super().__init__()
        self._message = self.DeclareAbstractInputPort("lcmt_force_torque", AbstractValue.Make(ForceTorque()))
        self.DeclareVectorOutputPort("force", 3, self._calc)

    def _calc(self, context: Context, output) -> None:
        message = self._message.Eval(context)
        output.SetFromVector(np.array([message.fx, message.fy, message.fz], dtype=float))


class ExternalTorqueForce(LeafSystem):
    """The contact force a controller reads from a Panda status (contact mode over LCM).

    ``f = pinv(J(q)^T) tau_ext`` (``systems.force_estimate.frame_force``: the same mapping as
    ``JointTorqueForceEstimate``), J the translational Jacobian of ``frame_name`` on ``plant`` (the
    controller's nominal model) at the status's q. Inputs ``state`` [q; v] (2n), ``joint_torque_external``
    tau_ext (n) [N m] (``PandaStatusReceiver``'s ``torque_external``); outputs ``measured_force`` (3)
    [N] (world) and ``axis_force`` (n_a) [N] (the learned ``axes``). Direct feedthrough, no state: the
    averaging, noise and filter are the robot's (the station's), docs/hardware.md.
    """

    def __init__(self, plant, frame_name: str, axes=AXIS_NAMES):
        super().__init__()
        self.kinematics = FrameKinematics(plant, frame_name)
        self.index = axis_indices(axes)
        nq, nv = self.kinematics.nq, self.kinematics.nv
        self._state = self.DeclareVectorInputPort("state", nq + nv)
        self._torque = self.DeclareVectorInputPort("joint_torque_external", nv)
        tickets = {self._state.ticket(), self._torque.ticket()}
        self._force = self.DeclareVectorOutputPort("measured_force", 3, self._calc, prerequisites_of_calc=tickets)
        self.DeclareVectorOutputPort("axis_force", len(self.index),
                                     lambda c, o: o.SetFromVector(self._force.Eval(c)[self.index]),
                                     prerequisites_of_calc=tickets)

    def _calc(self, context: Context, output) -> None:
        output.SetFromVector(frame_force(self.kinematics, self._state.Eval(context), self._torque.Eval(context)))
