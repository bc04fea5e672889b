"""Sign conventions of robot drivers' LCM messages, as data (one row per robot).

Drake's convention (RobotLocomotion/drake ``manipulation/README.md``, "Conventions"): a positive
measured torque accelerates the joint positively, and a positive *external* torque is one that would
deflect a stiffness controller positively. Some drivers publish other signs, "represented directly in
the LCM messages"; the README's table lists the swaps for the values *in the messages*:

=======  ========================  ========================
robot    measured absolute torque  measured external torque
=======  ========================  ========================
IIWA     negated                   correct
Jaco     correct                   negated
Panda    correct                   negated
=======  ========================  ========================

For the Panda, ``lcmt_panda_status.joint_torque_external`` is libfranka's ``tau_ext_hat_filtered``
(``lcmtypes/lcmt_panda_status.lcm``; drake-franka-driver copies it unchanged): minus the external
torque in Drake's convention. A station that stands for the driver publishes ``sign * tau`` of the
torque in Drake's convention; a controller reading the message multiplies by the same sign
(:meth:`RobotConventions.to_drake`; the sign is its own inverse). An in-process diagram uses Drake's
convention throughout (sign +1).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

__all__ = ["RobotConventions", "CONVENTIONS", "conventions_for"]


@dataclass(frozen=True)
class RobotConventions:
    """The signs of one robot's LCM status against Drake's convention: +1 correct, -1 negated.

    ``measured_torque_sign``: of the measured absolute joint torque (``joint_torque``);
    ``external_torque_sign``: of the external joint torque (``joint_torque_external``).
    """

    robot: str
    measured_torque_sign: int
    external_torque_sign: int

    def __post_init__(self) -> None:
        for name in ("measured_torque_sign", "external_torque_sign"):
            value = getattr(self, name)
            if isinstance(value, bool) or value not in (1, -1):
                raise ValueError(f"{name} must be 1 or -1, got {value!r}")

    def external_to_message(self, tau_external) -> np.ndarray:
        """Drake's external joint torque (n) [N m] as the driver publishes it."""
        return self.external_torque_sign * np.asarray(tau_external, dtype=float)

    def to_drake(self, tau_external_message) -> np.ndarray:
        """A message's ``joint_torque_external`` (n) [N m] in Drake's convention."""
        return self.external_torque_sign * np.asarray(tau_external_message, dtype=float)

    def with_external_sign(self, sign: int | None) -> "RobotConventions":
        """This row with ``external_torque_sign`` overridden (``None``: unchanged; ``hardware.external_torque_sign``)."""
        return self if sign is None else replace(self, external_torque_sign=int(sign))


# Drake's manipulation/README "Conventions" table, values in the LCM messages.
CONVENTIONS = {
    "iiwa": RobotConventions("iiwa", measured_torque_sign=-1, external_torque_sign=1),
    "jaco": RobotConventions("jaco", measured_torque_sign=1, external_torque_sign=-1),
    "panda": RobotConventions("panda", measured_torque_sign=1, external_torque_sign=-1),
}


def conventions_for(robot: str, external_torque_sign: int | None = None) -> RobotConventions:
    """The row of ``robot`` (a key of :data:`CONVENTIONS`), with ``external_torque_sign`` overriding
    its external-torque sign when given. ValueError naming ``robot`` for a robot not in the table."""
    if robot not in CONVENTIONS:
        raise ValueError(f"robot: no LCM sign convention for {robot!r} (known: {sorted(CONVENTIONS)})")
    return CONVENTIONS[robot].with_external_sign(external_torque_sign)
