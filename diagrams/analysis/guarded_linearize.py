"""Drake's ``Linearize`` made safe, its one-group adapter and finite differences (the derivation:
``diagrams/analysis/linearization.py``).

``Linearize`` (drake 1.51.1) accepts stateless, purely continuous or one-discrete-group systems and
*aborts the process* on the others: :func:`check_linearizable` classifies a system and raises
:class:`NotLinearizableError` first, :func:`linearize` calls Drake only after it.
:class:`FlattenedDiscreteSystem` turns an input-free discrete diagram of several groups into one
group, so ``Linearize`` (AutoDiff through every block) applies; :func:`finite_difference_jacobian`
differentiates ``EvalUniquePeriodicDiscreteUpdate`` by central differences (no AutoDiff needed).
"""
from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem_, OutputPortSelection
from pydrake.systems.primitives import Linearize
from pydrake.systems.scalar_conversion import TemplateSystem

from systems.arm import PlantScratch
from systems.validation import require_positive


# ----------------------------------------------------------------------------------------------
# guarded Linearize
# ----------------------------------------------------------------------------------------------
class NotLinearizableError(ValueError):
    """Drake's ``Linearize`` cannot handle this system/context (it would abort the process)."""


def check_linearizable(system, context) -> str:
    """Classify ``system`` for ``Linearize``: ``"stateless"``, ``"continuous"`` or ``"discrete"``.

    Raises :class:`NotLinearizableError` (naming the counts) for what Drake 1.51 cannot linearise
    and would abort on (``DRAKE_DEMAND``): mixed continuous and discrete state, more than one
    discrete state group (even with one period), several periodic timings, abstract state.
    """
    system.ValidateContext(context)
    n_continuous = context.num_continuous_states()
    n_groups = context.num_discrete_state_groups()
    n_abstract = context.num_abstract_states()
    timing = system.GetUniquePeriodicDiscreteUpdateAttribute()
    timing_text = ("no unique periodic discrete update" if timing is None else
                   f"unique period {timing.period_sec():g} s, offset {timing.offset_sec():g} s")
    summary = (f"{system.get_name() or type(system).__name__!r} has {n_continuous} continuous states, "
               f"{n_groups} discrete state groups, {n_abstract} abstract states ({timing_text})")
    if n_abstract:
        raise NotLinearizableError(f"cannot linearise: {summary}; abstract state is not supported")
    if n_continuous == 0 and n_groups == 0:
        return "stateless"
    if n_continuous and n_groups:
        raise NotLinearizableError(
            f"cannot linearise a mixed continuous/discrete system: {summary}. Drake's Linearize would "
            "abort the process. Linearise a discrete-time loop instead (DiscreteTimeApproximation of the "
            "plant, or a discrete plant) or use finite_difference_jacobian (docs/theory.md §8).")
    if n_continuous:
        return "continuous"
    is_difference, _ = system.IsDifferenceEquationSystem()
    if not is_difference:
        if timing is None:
            reason = "its discrete updates do not share one periodic timing (or are not periodic)"
        elif timing.offset_sec() != 0.0:
            reason = "its periodic update has a nonzero offset"
        else:
            reason = "Linearize needs exactly one discrete state group"
        raise NotLinearizableError(
            f"cannot linearise: {summary}; {reason}. Drake's Linearize would abort the process. Wrap an "
            "input-free discrete diagram in FlattenedDiscreteSystem (one group) or use "
            "finite_difference_jacobian.")
    return "discrete"


def linearize(system, context, input_port_index=None, output_port_index=None,
              equilibrium_check_tolerance: float = 1e-6):
    """Drake ``Linearize`` after :func:`check_linearizable` (raises instead of aborting).

    ``input_port_index`` / ``output_port_index`` default to no input / no output port.
    """
    from pydrake.systems.framework import InputPortSelection

    check_linearizable(system, context)
    try:
        return Linearize(system, context,
                         input_port_index=InputPortSelection.kNoInput if input_port_index is None else input_port_index,
                         output_port_index=OutputPortSelection.kNoOutput if output_port_index is None
                         else output_port_index,
                         equilibrium_check_tolerance=equilibrium_check_tolerance)
    except RuntimeError as error:
        if "scalar conversion" in str(error):
            raise NotLinearizableError(
                f"cannot linearise {system.get_name()!r}: a block does not support AutoDiff ({error}). Plain "
                "Python LeafSystems cannot be converted (docs/theory.md §8): use the @TemplateSystem twin (e.g. "
                "systems.dob.DobControllerT) or finite_difference_jacobian.") from error
        raise


# ----------------------------------------------------------------------------------------------
# one-group adapter and finite differences
# ----------------------------------------------------------------------------------------------
def _group_sizes(context) -> list[int]:
    return [context.get_discrete_state(i).size() for i in range(context.num_discrete_state_groups())]


def flat_discrete_state(context) -> np.ndarray:
    """All discrete groups of ``context`` concatenated (group order)."""
    groups = [np.asarray(context.get_discrete_state(i).CopyToVector())
              for i in range(context.num_discrete_state_groups())]
    return np.concatenate(groups) if groups else np.zeros(0)


def set_flat_discrete_state(context, x) -> None:
    """Inverse of :func:`flat_discrete_state`."""
    x = np.asarray(x)
    sizes = _group_sizes(context)
    if x.shape != (sum(sizes),):
        raise ValueError(f"x must have shape ({sum(sizes)},) (all discrete groups), got shape {x.shape}")
    start = 0
    for index, size in enumerate(sizes):
        context.SetDiscreteState(index, x[start:start + size])
        start += size


def flat_discrete_update(system, context) -> np.ndarray:
    """All groups of ``EvalUniquePeriodicDiscreteUpdate`` at ``context`` concatenated (group order)."""
    values = system.EvalUniquePeriodicDiscreteUpdate(context)
    groups = [np.asarray(values.get_vector(i).CopyToVector()) for i in range(values.num_groups())]
    return np.concatenate(groups) if groups else np.zeros(0)


def _check_wrappable(system, context) -> None:
    if system.num_input_ports() != 0:
        raise ValueError(f"FlattenedDiscreteSystem wraps input-free diagrams, {system.get_name()!r} has "
                         f"{system.num_input_ports()} input ports")
    if context.num_continuous_states() or context.num_abstract_states():
        raise NotLinearizableError(
            f"FlattenedDiscreteSystem needs a purely discrete system, {system.get_name()!r} has "
            f"{context.num_continuous_states()} continuous and {context.num_abstract_states()} abstract states")
    timing = system.GetUniquePeriodicDiscreteUpdateAttribute()
    if timing is None or timing.offset_sec() != 0.0:
        raise NotLinearizableError(f"FlattenedDiscreteSystem needs one periodic discrete update with offset 0, "
                                   f"{system.get_name()!r} has none")


@TemplateSystem.define("FlattenedDiscreteSystem_")
def FlattenedDiscreteSystem_(T):

    class Impl(LeafSystem_[T]):
        """One discrete group = all groups of a wrapped input-free discrete ``System_[T]``.

        Update: the wrapped system's ``EvalUniquePeriodicDiscreteUpdate``, evaluated in this thread's
        scratch context of the wrapped system (:class:`systems.arm.PlantScratch`: set the time and the
        state, evaluate, read back, with no callback of this adapter in between; one adapter serves
        every context, so nothing of a context is kept on it). Output port ``state``: the flat state.
        Scalar conversion converts the wrapped system (``ToScalarType``), so ``Linearize`` works when
        every block of the wrapped diagram supports AutoDiff.
        """

        def _construct(self, system, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self._inner = system
            self._scratch = PlantScratch(system)
            default = system.CreateDefaultContext()
            _check_wrappable(system, default)
            timing = system.GetUniquePeriodicDiscreteUpdateAttribute()
            self.period = timing.period_sec()
            self.sizes = _group_sizes(default)
            x0 = flat_discrete_state(default)
            index = self.DeclareDiscreteState(x0)
            self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
            self.DeclareStateOutputPort("state", index)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._inner.ToScalarType[T](), converter=converter)

        @property
        def inner(self):
            return self._inner

        def _update(self, context, discrete_state):
            scratch = self._scratch.context()
            scratch.SetTime(context.get_time())
            set_flat_discrete_state(scratch, context.get_discrete_state(0).CopyToVector())
            discrete_state.set_value(0, flat_discrete_update(self._inner, scratch))

    return Impl


FlattenedDiscreteSystem = FlattenedDiscreteSystem_[None]


def finite_difference_jacobian(system, context, step: float = 1e-6) -> np.ndarray:
    """d x(k+1) / d x(k) of ``system`` (all discrete groups flattened) by central differences of
    ``EvalUniquePeriodicDiscreteUpdate`` at the state in ``context`` (restored afterwards)."""
    require_positive("step", step)
    if system.GetUniquePeriodicDiscreteUpdateAttribute() is None:
        raise NotLinearizableError(f"{system.get_name()!r} has no unique periodic discrete update to differentiate")
    if context.num_continuous_states():
        raise NotLinearizableError(f"{system.get_name()!r} has {context.num_continuous_states()} continuous states; "
                                   "finite differences of the discrete update need a purely discrete system")
    x0 = flat_discrete_state(context).astype(float)
    N = x0.size
    J = np.zeros((N, N))
    try:
        for i in range(N):
            e = np.zeros(N)
            e[i] = step
            set_flat_discrete_state(context, x0 + e)
            plus = flat_discrete_update(system, context).astype(float)
            set_flat_discrete_state(context, x0 - e)
            minus = flat_discrete_update(system, context).astype(float)
            J[:, i] = (plus - minus) / (2.0 * step)
    finally:
        set_flat_discrete_state(context, x0)
    return J
