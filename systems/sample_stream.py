"""A source that plays per-sample values delivered while the simulation runs: :class:`StreamedSamples`.

At any time t in [kT, (k+1)T) its output ``samples`` is row k of the rows received so far (a
zero-order hold with the sample index of ``systems.environment.sample_index``, the one every
per-sample block uses, so it changes at the same doubles kT as theirs). The rows live in the
Context (abstract state), appended between two ``AdvanceTo`` calls by :meth:`StreamedSamples.extend`;
asking for a row not received yet is an error (the caller advanced too far), never a stale value.
Used by the contact mode's oracle twin in its own process (``diagrams.run.contact_twin``), which
receives the learned loop's exploration e(k) as the other process simulates it.
"""
from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from systems.environment import sample_index


class StreamedSamples(LeafSystem):
    """Output ``samples`` (``size``,): row k = sample_index(t, T) of the rows in the Context.

    ``T`` [s] the sample period. State: one abstract value, the (K, size) array of rows 0..K-1
    received so far (none in a default context).
    """

    def __init__(self, size: int, T: float):
        super().__init__()
        self.size, self.T = int(size), float(T)
        if self.size < 1 or not self.T > 0:
            raise ValueError(f"StreamedSamples: size must be >= 1 and T > 0, got size {size}, T {T}")
        self._rows = self.DeclareAbstractState(AbstractValue.Make(np.zeros((0, self.size))))
        self.DeclareVectorOutputPort("samples", self.size, self._calc,
                                     prerequisites_of_calc={self.time_ticket(), self.abstract_state_ticket(self._rows)})

    def rows(self, context: Context) -> np.ndarray:
        """(K, size) the rows received so far in ``context`` (do not modify)."""
        return context.get_abstract_state(self._rows).get_value()

    def extend(self, context: Context, rows) -> int:
        """Append ``rows`` ((r, size), the next samples in order) to ``context``'s; returns the count K."""
        rows = np.asarray(rows, dtype=float).reshape(-1, self.size)
        combined = np.vstack([self.rows(context), rows])
        context.get_mutable_abstract_state(self._rows).set_value(combined)
        return len(combined)

    def _calc(self, context: Context, output: BasicVector) -> None:
        k = sample_index(context.get_time(), self.T)
        rows = self.rows(context)
        if k >= len(rows):
            raise RuntimeError(f"StreamedSamples: sample {k} (t = {context.get_time():.6g} s) asked, only "
                               f"{len(rows)} received")
        output.SetFromVector(rows[k])


__all__ = ["StreamedSamples"]
