"""Linear-algebra facts the blocks' math shares (plain numpy).

:func:`spectral_radius` is the one spectral radius of the library: the Schur tests of the exosystem
(Assumption 3.2), of the LMI certificates (vertex closed loops, observer ``Wf + K3 Uf``), of the
PD baseline and of the frozen-environment policy evaluation all call it
(``tests/test_spectral_radius.py`` refuses an inline ``max |eig|`` anywhere else in
``systems/``, ``diagrams/``, ``scripts/``). It is re-exported by
``systems.lmi``, where users found it first.
"""
from __future__ import annotations

import numpy as np

__all__ = ["spectral_radius"]


def spectral_radius(matrix) -> float | np.ndarray:
    """``max |eigenvalue|`` of a square matrix (n, n) as a float (0 for an empty one), or of each
    matrix of a stack (..., n, n) as an array of shape (...,)."""
    matrix = np.asarray(matrix, dtype=float)
    if matrix.ndim > 2:
        if matrix.shape[-1] == 0:
            return np.zeros(matrix.shape[:-2])
        return np.max(np.abs(np.linalg.eigvals(matrix)), axis=-1)
    return float(np.max(np.abs(np.linalg.eigvals(matrix)))) if matrix.size else 0.0
