"""The documented stop of a run that every layer raises or reports (monitor, metrics, studies)."""
from __future__ import annotations


class SimulationDiverged(RuntimeError):
    """The run stopped instead of returning NaNs: a state went non-finite, a plant's joint speed
    left any physical range, or the run exceeded its wall-time budget. ``time`` [s], ``block`` and
    ``signal`` say where (``None`` when unknown)."""

    def __init__(self, message: str, time: float | None = None, block: str | None = None,
                 signal: str | None = None):
        super().__init__(message)
        self.time, self.block, self.signal = time, block, signal
