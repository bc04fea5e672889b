"""First-order low-pass on the force fed forward to the joint controller (docs/contact.md "The force
fed forward").

With ``a = exp(-2 pi f_c T)`` and period T, per component::

    y(k) = a y(k-1) + (1 - a) f(k)

(direct feedthrough: y(k) reacts to f(k) in the same sample, no added sample of delay). A linear
system, so a Drake ``LinearSystem`` of period T (no Python per tick) with state s(k) = y(k-1):
``s(k+1) = a s + (1 - a) f``, ``y = a s + (1 - a) f``. State starts at 0 (no force before contact).
"""
from __future__ import annotations

import math

import numpy as np
from pydrake.systems.primitives import LinearSystem

from systems.validation import require_positive

__all__ = ["force_feedforward_filter", "low_pass_coefficient"]


def low_pass_coefficient(cutoff_hz: float, T: float, name: str = "contact.feedforward_filter_hz") -> float:
    """``a = exp(-2 pi f_c T)`` of a first-order section with cut-off ``cutoff_hz`` [Hz] at period
    ``T`` [s]; raises ``ValueError`` naming ``name`` unless 0 < f_c < 1/(2T)."""
    cutoff_hz, T = float(require_positive(name, cutoff_hz)), float(require_positive("T", T))
    if not cutoff_hz < 0.5 / T:
        raise ValueError(f"{name} must be below the Nyquist frequency 1/(2T) = {0.5 / T:g} Hz, got {cutoff_hz:g}")
    return math.exp(-2.0 * math.pi * cutoff_hz * T)


def force_feedforward_filter(cutoff_hz: float, T: float, size: int) -> LinearSystem:
    """The module's filter on ``size`` components [N], as a discrete ``LinearSystem`` of period ``T``."""
    a = low_pass_coefficient(cutoff_hz, T)
    eye = np.eye(int(size))
    return LinearSystem(a * eye, (1.0 - a) * eye, a * eye, (1.0 - a) * eye, float(T))
