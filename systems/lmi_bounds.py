"""The disturbance bounds of a DOB certificate, in either of its two forms (docs/certificate.md).

Both certificate forms (vertex, ``systems.lmi``; sector, ``systems.lmi_sector``) bound the lumped
disturbance ``w`` (r components, torque units for the default model) and its exosystem mismatch
``delta`` in one of two ways:

* **scalar** (a number): ``|w|_2 <= wbar``, ``|delta|_2 <= dbar`` -- a ball; the LMI weights them with
  ``mu_w I``, ``mu_d I`` and the budget is ``wbar^2 mu_w + dbar^2 mu_d <= 1 - lam``;
* **per joint** (a vector, one entry per component of ``w``): ``|w_i| <= wbar_i``,
  ``|delta_i| <= dbar_i`` -- a box; the LMI weights them with ``diag(mu_w)``, ``diag(mu_d)`` and the
  budget is ``sum_i wbar_i^2 mu_w,i + sum_i dbar_i^2 mu_d,i <= 1 - lam``. Since
  ``w' diag(mu_w) w <= sum_i wbar_i^2 mu_w,i`` on the box, the same dissipation argument gives the
  invariance of ``E``. A joint with a small disturbance then no longer carries the largest joint's.

The form of a design is the shape of its bounds (:func:`form_of`). One home for how each form
enters the LMIs (:func:`weight`), the budget (:func:`budget_use`), the saturation region
(:func:`reach`) and a run's measurement (:func:`measured_max`, :func:`exceeded`). Plain numpy.
"""
from __future__ import annotations

import numpy as np

from systems.validation import require_finite

__all__ = ["BOUND_FORMS", "form_of", "as_bound", "weight", "budget_use", "reach", "measured_max", "exceeded",
           "describe", "scale_of", "unmatched_basis"]

BOUND_FORMS = ("scalar", "per_joint")


def form_of(bound) -> str:
    """``"per_joint"`` for a vector of bounds, ``"scalar"`` for a number."""
    return "per_joint" if np.ndim(bound) == 1 else "scalar"


def as_bound(name: str, value, r: int, positive: bool = True) -> float | np.ndarray:
    """A validated bound: a float (scalar form) or an (r,) array (per-joint form); every entry
    > 0 (``positive``) or >= 0. ``ValueError`` naming ``name`` otherwise."""
    array = require_finite(name, value)
    if array.ndim > 1 or (array.ndim == 1 and array.shape != (r,)):
        raise ValueError(f"{name} must be a number (a bound on the 2-norm) or have shape ({r},) (one bound per "
                         f"component of w), got shape {array.shape}")
    low_ok = np.all(array > 0) if positive else np.all(array >= 0)
    if not low_ok:
        raise ValueError(f"{name} must be {'> 0' if positive else '>= 0'}, got {np.round(array, 6).tolist()}")
    return float(array) if array.ndim == 0 else array.astype(float)


def scale_of(bound) -> float:
    """One positive number of the size of ``bound`` (the number itself; a vector's largest entry),
    the scale of the observer error w~ in the programs' coordinates."""
    return float(np.max(bound))


def weight(mu, r: int) -> np.ndarray:
    """The LMI block of a bounded input: ``mu I_r`` (scalar ``mu``) or ``diag(mu)`` ((r,) ``mu``)."""
    return np.diag(np.broadcast_to(np.asarray(mu, dtype=float), (r,)).astype(float))


def budget_use(bound, mu) -> float:
    """``wbar^2 mu_w`` (scalar form) or ``sum_i wbar_i^2 mu_w,i`` (per joint): what the input may add
    to V(k+1) at its bound."""
    return float(np.sum(np.asarray(bound, dtype=float) ** 2 * np.asarray(mu, dtype=float)))


def reach(C: np.ndarray, bound) -> np.ndarray:
    """Largest ``|(C w)_i|`` per row over the bound's set: ``bound |C_i|_2`` on the ball,
    ``sum_j |C_ij| bound_j`` on the box ((rows,))."""
    C = np.asarray(C, dtype=float)
    if form_of(bound) == "scalar":
        return float(bound) * np.linalg.norm(C, axis=1)
    return np.abs(C) @ np.asarray(bound, dtype=float)


def measured_max(values: np.ndarray, form: str) -> float | np.ndarray:
    """The measurement of one form over the rows of ``values`` (K, r): max 2-norm (scalar form) or
    the max |.| of every component (per joint, (r,)); 0 for no rows."""
    values = np.asarray(values, dtype=float)
    if form == "scalar":
        return float(np.max(np.linalg.norm(values, axis=1))) if len(values) else 0.0
    return np.max(np.abs(values), axis=0) if len(values) else np.zeros(values.shape[1])


def exceeded(measured, bound) -> list[int]:
    """The components whose measurement exceeds the bound ([0] for a scalar bound that is exceeded)."""
    measured, bound = np.atleast_1d(np.asarray(measured, dtype=float)), np.atleast_1d(np.asarray(bound, dtype=float))
    return [int(i) for i in np.flatnonzero(measured > np.broadcast_to(bound, measured.shape))]


def unmatched_basis(Gamma: np.ndarray) -> np.ndarray:
    """An orthonormal basis (N, N - n) of the complement of range(Gamma) (N, n): the directions of
    the state the input cannot reach, where the reference's unmatched part r = (I - Gamma pinv(Gamma))
    Lambda lies (r = Pi Pi' r; a bound |r| <= rbar is |Pi' r| <= rbar). From the SVD of Gamma."""
    U, singular, _ = np.linalg.svd(np.asarray(Gamma, dtype=float), full_matrices=True)
    rank = int(np.sum(singular > singular[0] * max(Gamma.shape) * np.finfo(float).eps))
    return U[:, rank:]


def describe(bound, digits: int = 4) -> str:
    """A bound for messages: ``0.3708`` or ``[0.35, 4.36, ...]``."""
    if form_of(bound) == "scalar":
        return f"{float(bound):.{digits}g}"
    return "[" + ", ".join(f"{float(v):.{digits}g}" for v in bound) + "]"
