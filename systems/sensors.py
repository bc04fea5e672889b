"""Force sensor with noise and dropouts (fault scenarios, issue "robustness").

The controllers' feed-forward of the environment torque (eq. 53) needs the interaction force; in
a real cell it comes from a force sensor. :class:`ForceSensor` sits between the commanded /
applied force fe(k) and the controllers' :class:`~systems.reference.InteractionTorque` and returns

    measured(k) = fe(k) + noise(k)      noise ~ N(0, noise_std^2) per axis, seeded
    measured(k) = measured(k-1)         with probability dropout_probability (held last value)

The noise and dropout draws depend only on (sequence key, k), like the exploration sequence, so a
run is reproducible and two loops can share one sensor sequence. The plant always receives the true
force.

Randomness (``systems.sampling.ContextSeed``): each sensor is a small Diagram of the measuring leaf
block and a Drake ``RandomSource`` whose draw selects the sequence of the context. In a default
context the key is ``(seed,)``: the sequence of the constructor's ``seed``, as before;
``diagram.SetRandomContext(context, RandomGenerator(s))`` gives another sequence per generator seed
(the same one for the same s), ``SetDefaultContext`` the constructor's again.
"""
from __future__ import annotations

import functools

import numpy as np
from pydrake.systems.framework import BasicVector, Context, Diagram, DiscreteValues, LeafSystem
from pydrake.systems.primitives import Integrator

from systems.environment import sample_index
from systems.sampling import ContextSeed, build_seeded
from systems.validation import require_in_interval, require_nonnegative, require_positive

_CHUNK = 4096   # samples per generated block of draws


@functools.lru_cache(maxsize=16)
def _sensor_block(key: tuple[int, ...], n_axes: int, chunk: int, index: int) -> tuple[np.ndarray, np.ndarray]:
    """Draws of samples [index chunk, (index + 1) chunk): (noise (chunk, n_axes) ~ N(0, 1), dropout
    uniforms (chunk,)), from ``default_rng([key[0], 0xF0CE, index, *key[1:]])``. A bounded memo of a pure
    function of its arguments (functools.lru_cache: thread-safe); the arrays are read-only."""
    rng = np.random.default_rng([key[0], 0xF0CE, index, *key[1:]])
    noise, uniform = rng.standard_normal((chunk, n_axes)), rng.uniform(size=chunk)
    noise.setflags(write=False)
    uniform.setflags(write=False)
    return noise, uniform


def sensor_draw(key: tuple[int, ...], n_axes: int, k: int, chunk: int = _CHUNK) -> tuple[np.ndarray, float]:
    """(noise (n_axes,), dropout uniform) of sample k for the sequence ``key``: a function of (key, k)
    only (``key`` from ``systems.sampling.ContextSeed``: ``(seed,)`` in a default context)."""
    index, offset = divmod(int(k), chunk)
    noise, uniform = _sensor_block(tuple(key), int(n_axes), int(chunk), index)
    return noise[offset], float(uniform[offset])


def _sensor_settings(T: float, noise_std: float, dropout_probability: float) -> tuple[float, float, float]:
    """Checked (T [s], noise std [N], dropout probability in [0, 1)) of a force sensor."""
    return (float(require_positive("T", T)), float(require_nonnegative("faults.force_noise_std", noise_std)),
            float(require_in_interval("faults.force_dropout_probability", dropout_probability, 0.0, 1.0,
                                      low_open=False, high_open=True)))


class _ForceSensorCore(LeafSystem):
    """The measuring block of :class:`ForceSensor`: inputs ``force`` (n_axes), ``seed_draw`` (1);
    output ``measured_force`` (direct feedthrough); discrete state: last output, the seed latch."""

    def __init__(self, n_axes: int, T: float, noise_std: float, dropout_probability: float, seed: int,
                 draw: float):
        super().__init__()
        self.T, self.noise_std, self.dropout_probability = _sensor_settings(T, noise_std, dropout_probability)
        self.n_axes = int(n_axes)
        self._force = self.DeclareVectorInputPort("force", n_axes)
        self._seed = ContextSeed(self, seed, draw)
        self._last = self.DeclareDiscreteState(n_axes)
        self.DeclarePeriodicDiscreteUpdateEvent(self.T, 0.0, self._update)
        self.DeclareVectorOutputPort("measured_force", n_axes, self._calc,
                                     prerequisites_of_calc={self._force.ticket(), self.time_ticket(),
                                                            self.xd_ticket(), *self._seed.tickets()})

    def _measure(self, context: Context) -> np.ndarray:
        k = sample_index(context.get_time(), self.T)
        noise, u = sensor_draw(self._seed.key(context), self.n_axes, k)
        if k > 0 and u < self.dropout_probability:
            return context.get_discrete_state(self._last).value().copy()
        return self._force.Eval(context) + self.noise_std * noise

    def _calc(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._measure(context))

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        discrete_state.set_value(self._last, self._measure(context))


class ForceSensor(Diagram):
    """Noisy force measurement with dropouts (held last value). Input ``force`` (n_axes), output
    ``measured_force`` (direct feedthrough); period T. A Diagram of :class:`_ForceSensorCore` and its
    seed source (module docstring: the sequence is the context's, ``seed`` in a default context)."""

    def __init__(self, n_axes: int, T: float, noise_std: float = 0.0, dropout_probability: float = 0.0,
                 seed: int = 0):
        super().__init__()
        core = build_seeded(self, lambda draw: _ForceSensorCore(n_axes, T, noise_std, dropout_probability, seed, draw),
                            ("force",), ("measured_force",), "sensor")
        self.core = core
        self.T, self.noise_std, self.dropout_probability, self.n_axes = (
            core.T, core.noise_std, core.dropout_probability, core.n_axes)


class _AveragingSensorCore(LeafSystem):
    """The measuring block of :class:`AveragingForceSensor`: inputs ``integral`` I (n_axes) [N s] (the
    sensor's ``Integrator`` of the force), ``seed_draw`` (1); discrete state [I(kT); measured(k-1)] and
    the seed latch. No continuous state and no callback at the integrator's stages: it reads I at
    the sample instants only."""

    def __init__(self, n_axes: int, T: float, noise_std: float, bias, dropout_probability: float, seed: int,
                 draw: float):
        super().__init__()
        self.T, self.noise_std, self.dropout_probability = _sensor_settings(T, noise_std, dropout_probability)
        self.n_axes = n = int(n_axes)
        bias = np.broadcast_to(np.asarray(bias, dtype=float), (n,)).copy()
        if not np.all(np.isfinite(bias)):
            raise ValueError(f"contact.force_bias_N must be finite, got {bias.tolist()}")
        self.bias = bias
        self._integral = self.DeclareVectorInputPort("integral", n)
        self._seed = ContextSeed(self, seed, draw)
        self._memory = self.DeclareDiscreteState(np.concatenate([np.zeros(n), bias]))
        self.DeclarePeriodicDiscreteUpdateEvent(self.T, 0.0, self._update)
        tickets = {self._integral.ticket(), self.xd_ticket(), self.time_ticket()}
        self._average = self.DeclareVectorOutputPort("average_force", n, self._calc_average,
                                                     prerequisites_of_calc=tickets)
        self._measured = self.DeclareVectorOutputPort("measured_force", n, self._calc_measured,
                                                      prerequisites_of_calc=tickets | self._seed.tickets())

    def _average_now(self, context: Context) -> np.ndarray:
        if sample_index(context.get_time(), self.T) == 0:
            return np.zeros(self.n_axes)
        previous = context.get_discrete_state(self._memory).value()[:self.n_axes]
        return (self._integral.Eval(context) - previous) / self.T

    def _calc_average(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._average_now(context))

    def _calc_measured(self, context: Context, output: BasicVector) -> None:
        k = sample_index(context.get_time(), self.T)
        last = context.get_discrete_state(self._memory).value()[self.n_axes:]
        if k == 0:
            output.SetFromVector(last)
            return
        noise, u = sensor_draw(self._seed.key(context), self.n_axes, k - 1)   # the draw of the averaged sample
        if u < self.dropout_probability:
            output.SetFromVector(last)
            return
        output.SetFromVector(self._average.Eval(context) + self.bias + self.noise_std * noise)

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        discrete_state.set_value(self._memory, np.concatenate([self._integral.Eval(context),
                                                               self._measured.Eval(context)]))


def _force_integrator(builder, core) -> dict:
    """The sensor's Drake ``Integrator`` I(t) = integral of ``force`` (C++, evaluated with the plant at
    every integrator stage), feeding the core's ``integral``: {``"force"``: its input}."""
    integrator = builder.AddNamedSystem("integral", Integrator(core.n_axes))
    builder.Connect(integrator.get_output_port(), core.GetInputPort("integral"))
    return {"force": [integrator.get_input_port()]}


class AveragingForceSensor(Diagram):
    """Force sensor of contact mode: the sample-averaged true force, with noise, bias and dropouts.

    The measurement attributed to sample k (the action taken at kT) is the boxcar average of the
    true force over [kT, (k+1)T] (an anti-alias filter; docs/theory.md §10)::

        f_avg(k)      = (I((k+1)T) - I(kT)) / T,        I(t) = integral_0^t force dt
        measured(k)   = f_avg(k) + bias + noise_std n(k) n(k) ~ N(0, 1) per axis, seeded (sequence key, k)
        measured(k)   = measured(k-1)                      with probability dropout_probability

    I is the continuous state of the block's Drake ``Integrator`` (integrated with the plant by the
    error-controlled integrator, so the average is exact to the integrator's accuracy; no Python
    runs at the integrator's stages). Both outputs are available at
    the sample instant (k+1)T, when the interval is complete: ``measured_force`` and ``average_force``
    (f_avg without noise, bias or dropout; for evaluation) at time t = (k+1)T show sample k. Before
    the first interval is complete (t = 0) they show ``bias`` and 0. Read them at sample instants
    only (between samples they show a partial average).

    Input ``force`` (n_axes) [N]. A Diagram of the ``Integrator`` (continuous state I),
    :class:`_AveragingSensorCore` (discrete state [I(kT) (n_axes); measured(k-1) (n_axes)]) and its seed
    source (module docstring).
    """

    def __init__(self, n_axes: int, T: float, noise_std: float = 0.0, bias=0.0, dropout_probability: float = 0.0,
                 seed: int = 0):
        super().__init__()
        core = build_seeded(self, lambda draw: _AveragingSensorCore(n_axes, T, noise_std, bias, dropout_probability,
                                                                     seed, draw), ("force",),
                            ("average_force", "measured_force"), "sensor", wire=_force_integrator)
        self.core = core
        self.T, self.noise_std, self.dropout_probability, self.n_axes, self.bias = (
            core.T, core.noise_std, core.dropout_probability, core.n_axes, core.bias)
