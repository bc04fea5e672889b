"""Force sensor with noise and dropouts (fault scenarios, issue "robustness").

The controllers' feed-forward of the environment torque (eq. 53) needs the interaction force; in
a real cell it comes from a force sensor. :class:`ForceSensor` sits between the commanded /
applied force fe(k) and the controllers' :class:`~systems.reference.InteractionTorque` and returns

    measured(k) = fe(k) + noise(k)      noise ~ N(0, noise_std^2) per axis, seeded
    measured(k) = measured(k-1)         with probability dropout_probability (held last value)

The noise and dropout draws depend only on (seed, k), like the exploration sequence, so a run is
reproducible and two loops can share one sensor sequence. The plant always receives the true force.
"""
from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from systems.environment import sample_index
from systems.validation import require_in_interval, require_nonnegative, require_positive


class SensorSequence:
    """Deterministic (noise, dropout) draws per sample k: a function of (seed, k) only."""

    def __init__(self, seed: int, n_axes: int, chunk: int = 4096):
        self.seed, self.n_axes, self.chunk = int(seed), int(n_axes), int(chunk)
        self._blocks: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def draw(self, k: int) -> tuple[np.ndarray, float]:
        index, offset = divmod(int(k), self.chunk)
        block = self._blocks.get(index)
        if block is None:
            if len(self._blocks) >= 4:
                self._blocks.pop(next(iter(self._blocks)))
            rng = np.random.default_rng([self.seed, 0xF0CE, index])
            block = self._blocks[index] = (rng.standard_normal((self.chunk, self.n_axes)), rng.uniform(size=self.chunk))
        return block[0][offset], float(block[1][offset])


class ForceSensor(LeafSystem):
    """Noisy force measurement with dropouts (held last value). Input ``force`` (n_axes), output
    ``measured_force`` (direct feedthrough); discrete state = last output (period T)."""

    def __init__(self, n_axes: int, T: float, noise_std: float = 0.0, dropout_probability: float = 0.0,
                 seed: int = 0):
        super().__init__()
        self.T = float(require_positive("T", T))
        self.noise_std = float(require_nonnegative("faults.force_noise_std", noise_std))
        self.dropout_probability = require_in_interval("faults.force_dropout_probability", dropout_probability,
                                                       0.0, 1.0, low_open=False, high_open=True)
        self.n_axes = int(n_axes)
        self._sequence = SensorSequence(seed, n_axes)
        self._force = self.DeclareVectorInputPort("force", n_axes)
        self._last = self.DeclareDiscreteState(n_axes)
        self.DeclarePeriodicDiscreteUpdateEvent(self.T, 0.0, self._update)
        self.DeclareVectorOutputPort("measured_force", n_axes, self._calc,
                                     prerequisites_of_calc={self._force.ticket(), self.time_ticket(),
                                                            self.xd_ticket()})

    def _measure(self, context: Context) -> np.ndarray:
        k = sample_index(context.get_time(), self.T)
        noise, u = self._sequence.draw(k)
        if k > 0 and u < self.dropout_probability:
            return context.get_discrete_state(self._last).value().copy()
        return self._force.Eval(context) + self.noise_std * noise

    def _calc(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._measure(context))

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        discrete_state.set_value(self._last, self._measure(context))
