"""The low-pass on the force fed forward (systems/force_filter.py) against its closed form, simulated
as the Drake system it is, and its bad inputs."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from systems.force_filter import force_feedforward_filter

T = 0.01


def test_step_response_is_one_minus_a_to_the_k_plus_one_with_no_added_delay():
    """A step of (2, -1, 0.5) N from t = 0: y(k) = f (1 - a^(k+1)), a = exp(-2 pi f_c T) written out here.
    Tolerance 1e-12 relative: a recursion of 50 multiply-adds in double precision."""
    cutoff, force = 2.0, np.array([2.0, -1.0, 0.5])
    builder = DiagramBuilder()
    source = builder.AddSystem(ConstantVectorSource(force))
    block = builder.AddSystem(force_feedforward_filter(cutoff, T, 3))
    builder.Connect(source.get_output_port(), block.get_input_port())
    logger = LogVectorOutput(block.get_output_port(), builder, T)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(49 * T + 1e-9)
    log = logger.FindLog(simulator.get_context())
    a = math.exp(-2.0 * math.pi * cutoff * T)
    k = np.arange(50)
    expected = np.outer(1.0 - a ** (k + 1), force)
    np.testing.assert_allclose(log.data().T[:50], expected, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("cutoff", [0.0, -1.0, 50.0, 80.0])
def test_a_cutoff_outside_zero_to_nyquist_raises_naming_the_field(cutoff):
    with pytest.raises(ValueError, match="contact.feedforward_filter_hz"):
        force_feedforward_filter(cutoff, T, 3)
