"""Compile (or load from numba's cache) the learners' kernels before a run, and say how long it took.

The learners' compiled updates (:mod:`systems.kernels`) compile on their first call in a process
that finds no cache (numba's ``cache=True``: once per machine and numba version); the main job calls
:func:`warm_up` first, so that this time is measured apart from the simulations and reported
(metrics.json ``timing.kernels_compile_s``, docs/performance.md).
"""
from __future__ import annotations

import time

import numpy as np

from systems.contact_learning import ContactAxisLearner
from systems.kernels import default_backend
from systems.qlearning import AxisLearner


def warm_up() -> float:
    """One update of an :class:`AxisLearner` and of a :class:`ContactAxisLearner` with the default
    backend (:func:`systems.kernels.default_backend`; the same argument types as every later call,
    so numba compiles or loads exactly what the runs use); returns the wall seconds [s] (0 with the
    numpy backend)."""
    if default_backend() != "numba":
        return 0.0
    start = time.perf_counter()
    eta = np.array([0.01, 0.05])
    learner = AxisLearner()
    learner.update(learner.initial_state(), eta, 0.1, eta)
    contact = ContactAxisLearner()
    contact.update(contact.initial_state(), eta, 0.01, 1.0, eta)
    return time.perf_counter() - start


__all__ = ["warm_up"]
