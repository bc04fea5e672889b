"""First-order low-pass on the force fed forward to the joint controller (docs/contact.md "The force
fed forward").

With the gain ``g = 1 - exp(-2 pi f_c T)`` of ``systems.force_estimate.low_pass_coefficient`` (the one
home of the first-order section's coefficient) and period T, per component::

    y(k) = y(k-1) + g (f(k) - y(k-1))

(direct feedthrough: y(k) reacts to f(k) in the same sample, no added sample of delay). A linear
system, so a Drake ``LinearSystem`` of period T (no Python per tick) with state s(k) = y(k-1):
``s(k+1) = (1 - g) s + g f``, ``y = (1 - g) s + g f``. State starts at 0 (no force before contact).
"""
from __future__ import annotations

import numpy as np
from pydrake.systems.primitives import LinearSystem

from systems.force_estimate import low_pass_coefficient
from systems.validation import require_positive

__all__ = ["force_feedforward_filter"]


def force_feedforward_filter(cutoff_hz: float, T: float, size: int) -> LinearSystem:
    """The module's filter on ``size`` components [N], as a discrete ``LinearSystem`` of period ``T``
    [s]; raises ``ValueError`` naming ``contact.feedforward_filter_hz`` unless 0 < f_c < 1/(2T)."""
    cutoff_hz = float(require_positive("contact.feedforward_filter_hz", cutoff_hz))
    T = float(require_positive("T", T))
    if not cutoff_hz < 0.5 / T:
        raise ValueError(f"contact.feedforward_filter_hz must be below the Nyquist frequency 1/(2T) = {0.5 / T:g} Hz, "
                         f"got {cutoff_hz:g}")
    g = low_pass_coefficient(cutoff_hz, T)
    eye = np.eye(int(size))
    return LinearSystem((1.0 - g) * eye, g * eye, (1.0 - g) * eye, g * eye, T)
