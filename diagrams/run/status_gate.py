"""Between the robot's bus and the controller: only usable statuses pass (docs/hardware.md).

:class:`StatusGate` subscribes to ``PANDA_STATUS`` on the robot's bus, checks every message with
``systems.panda_status`` (decodes, ``num_joints``, finite fields, ``utime`` not going backwards) and
republishes the accepted bytes unchanged on the controller's own bus (``LcmControllerHandles.status_lcm``);
the first refused status latches: nothing is forwarded after it, and the runner requests the stop
``BAD_STATUS`` (``BadStatusError`` naming the field). So no Drake system of the controller ever sees a
status it cannot use (``PandaStatusReceiver`` aborts on a wrong ``num_joints``; a NaN q fails the
controller's ``MultibodyPlant.SetPositions``). The gate is one run's object, made by the runner
(lock-step or real time) and pumped by it before each controller tick.

:class:`StatusFaults`: the station's status faults of ``faults.status_stop_at`` / ``status_nan_at`` /
``status_wrong_joints_at`` [s] (from that time on: no status / NaN in ``joint_position`` / 6 joints).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

from systems.panda_lcm import STATUS_CHANNEL
from systems.panda_status import decode_status, status_problem


class StatusGate:
    """``bus`` (the robot's ``DrakeLcm``) -> checked -> ``controller_bus`` (the controller's own), for an
    ``n``-joint controller. Counters ``accepted``, ``refused``; ``problem`` (the first refusal's text, the
    field named) and ``refused_at`` [s] (``clock()`` then); ``last_status`` (the last accepted message)."""

    def __init__(self, bus, controller_bus, n: int, clock=time.monotonic):
        self.bus, self.controller_bus, self.n, self.clock = bus, controller_bus, int(n), clock
        self.last_utime: int | None = None
        self.last_status = None
        self.problem: str | None = None
        self.refused_at: float | None = None
        self.accepted = self.refused = 0
        self.open = True
        bus.Subscribe(STATUS_CHANNEL, self._receive)

    def _receive(self, data: bytes) -> None:
        if not self.open:
            return
        if self.problem is not None:
            self.refused += 1
            return
        message, problem = decode_status(data)
        if problem is None:
            problem = status_problem(message, self.n, self.last_utime)
        if problem is not None:
            self.problem, self.refused_at = problem, self.clock()
            self.refused += 1
            return
        self.last_utime, self.last_status = message.utime, message
        self.accepted += 1
        self.controller_bus.Publish(STATUS_CHANNEL, data)

    def pump(self, timeout_ms: int = 0) -> None:
        """Handle the robot's bus now (waiting up to ``timeout_ms`` for a first message)."""
        self.bus.HandleSubscriptions(int(timeout_ms))

    def close(self) -> None:
        """Forward nothing more (the controller has finished)."""
        self.open = False


@dataclass(frozen=True)
class StatusFaults:
    """Times [s] (station clock) from which the station publishes no status (``stop_at``), NaN in
    ``joint_position`` (``nan_at``) or one joint too few (``wrong_joints_at``); None: never."""

    stop_at: float | None = None
    nan_at: float | None = None
    wrong_joints_at: float | None = None

    @classmethod
    def of(cls, faults) -> "StatusFaults":
        """The status faults of a ``FaultConfig``."""
        return cls(faults.status_stop_at, faults.status_nan_at, faults.status_wrong_joints_at)

    def at(self, t: float) -> str | None:
        """``"stop"``, ``"nan"``, ``"wrong_joints"`` or None at time ``t`` [s] (a stop wins)."""
        for name, start in (("stop", self.stop_at), ("nan", self.nan_at), ("wrong_joints", self.wrong_joints_at)):
            if start is not None and t >= start - 1e-9:
                return name
        return None

    @property
    def any(self) -> bool:
        return any(v is not None for v in (self.stop_at, self.nan_at, self.wrong_joints_at))
