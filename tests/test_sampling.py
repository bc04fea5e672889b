"""GuardedHold: a zero-order hold that keeps (not raises) the error of an input it cannot evaluate."""
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput, ZeroOrderHold

from systems.arm import UnreachableError
from systems.sampling import GuardedHold

T = 0.1


class Ramp(LeafSystem):
    """y(t) = t, raising ``error`` for t in ``bad`` (a set of sample indices)."""

    def __init__(self, bad, error=UnreachableError):
        super().__init__()
        self.bad, self.error = set(bad), error
        self.DeclareVectorOutputPort("y", 1, self._calc)

    def _calc(self, context, output: BasicVector):
        k = int(round(context.get_time() / T))
        if k in self.bad:
            raise self.error(f"sample {k}")
        output.SetFromVector([context.get_time()])


def simulate(hold, bad, until=1.0):
    builder = DiagramBuilder()
    ramp = builder.AddSystem(Ramp(bad))
    builder.AddSystem(hold)
    builder.Connect(ramp.get_output_port(), hold.get_input_port())
    log = LogVectorOutput(hold.get_output_port(), builder, T)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(until)
    context = simulator.get_context()
    return log.FindLog(context), hold.GetMyContextFromRoot(context)


def test_without_errors_it_is_a_zero_order_hold():
    guarded, _ = simulate(GuardedHold(1, T, (UnreachableError,)), bad=())
    plain, _ = simulate(ZeroOrderHold(T, 1), bad=())
    assert np.array_equal(guarded.sample_times(), plain.sample_times())
    assert np.array_equal(guarded.data(), plain.data())
    # at t = kT the held value is the sample of (k-1)T
    assert np.allclose(guarded.data()[0, 1:], np.arange(len(guarded.sample_times()) - 1) * T)


def test_a_failed_sample_keeps_the_previous_value_and_the_first_error_with_its_time():
    hold = GuardedHold(1, T, (UnreachableError,))
    log, context = simulate(hold, bad={4, 6})
    values = log.data()[0]
    assert values[5] == pytest.approx(3 * T) and values[6] == pytest.approx(5 * T)   # sample 4 skipped
    assert values[7] == pytest.approx(5 * T)                                          # sample 6 skipped
    time, error = hold.failure(context)
    assert time == pytest.approx(4 * T) and isinstance(error, UnreachableError) and str(error) == "sample 4"


def test_other_errors_propagate():
    with pytest.raises(ZeroDivisionError):
        builder = DiagramBuilder()
        ramp = builder.AddSystem(Ramp({2}, ZeroDivisionError))
        hold = builder.AddSystem(GuardedHold(1, T, (UnreachableError,)))
        builder.Connect(ramp.get_output_port(), hold.get_input_port())
        Simulator(builder.Build()).AdvanceTo(1.0)
