"""The PD baseline's default gains on any arm: a per-joint rule, adapted until the sampled loop is stable.

Rule (per joint i, natural frequency ``wn`` [rad/s], damping ratio ``zeta``): ``Kp_i = M_ii(q0) wn^2``,
``Kd_i = 2 zeta wn M_ii(q0)``. The loop ``u = -Kp e - Kd e_dot`` (+ nominal gravity) runs at the
sample period T on the nominal ZOH model (``Phi``, ``Gamma``, 2n states, docs/theory.md §6): its
sampled closed loop is ``Phi - Gamma [diag(Kp) diag(Kd)]``. The diagonal rule ignores the coupling
of the mass matrix and the joints' own damping, so on some arms the default ``wn`` = 20 rad/s is
unstable when sampled (the Unitree Z1: spectral radius 1.57 at its q0; the xArm7 1.60,
docs/robots.md). :func:`default_pd_gains` then lowers ``wn`` by :data:`BANDWIDTH_STEP` until the
sampled loop is stable with a gain margin: spectral radius < 1 with both gains as given *and*
multiplied by :data:`GAIN_MARGIN` (a true arm up to a third lighter than the model), and says so
(:attr:`PdGains.note`). No ``wn`` down to :data:`MIN_BANDWIDTH_RAD_S` passing is a ``ValueError``
naming ``robot.pd_Kp`` / ``robot.pd_Kd`` (then give them).

Why a gain margin and not a margin on the radius itself: a joint whose own damping b_i dominates its
inertia (the Z1's and the xArm7's last joints: M_ii ~ 1e-4 .. 1e-3 kg m^2 against b_i = 1-2 N m s)
has a slow real pole ``-Kp_i / b_i`` at every ``wn``: the radius is 0.9999 however low ``wn`` is, and
stable. Plain numpy; units SI.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from systems.linalg import spectral_radius

__all__ = ["PdGains", "sampled_pd_loop", "default_pd_gains", "given_pd_gains", "BANDWIDTH_RAD_S", "DAMPING_RATIO", "BANDWIDTH_STEP",
           "MIN_BANDWIDTH_RAD_S", "GAIN_MARGIN"]

BANDWIDTH_RAD_S = 20.0       # wn of the rule [rad/s] (the Panda: stable at 100 Hz with the margin)
DAMPING_RATIO = 0.7
BANDWIDTH_STEP = 0.8         # wn <- 0.8 wn while the sampled loop fails
MIN_BANDWIDTH_RAD_S = 1.0    # below this, no default: robot.pd_Kp / robot.pd_Kd must be given
GAIN_MARGIN = 1.5            # the sampled loop must be stable with both gains x this factor too


@dataclass(frozen=True)
class PdGains:
    """The PD gains and how they were chosen.

    Attributes:
        Kp [N m/rad], Kd [N m s/rad]: (n,) per joint.
        bandwidth_rad_s: the rule's ``wn`` used (None: the gains were given).
        spectral_radius: of the sampled closed loop with these gains (< 1).
        margin_spectral_radius: with both gains x :data:`GAIN_MARGIN` (None for given gains).
        tried: ``((wn, spectral radius, with the margin), ...)`` of every ``wn`` refused before.
    """

    Kp: np.ndarray
    Kd: np.ndarray
    bandwidth_rad_s: float | None
    spectral_radius: float
    margin_spectral_radius: float | None = None
    tried: tuple = ()

    @property
    def adapted(self) -> bool:
        """Whether the rule lowered ``wn`` below :data:`BANDWIDTH_RAD_S`."""
        return bool(self.tried)

    @property
    def note(self) -> str | None:
        """One line saying that the rule adapted, and why (None when it did not)."""
        if not self.tried:
            return None
        first = self.tried[0]
        return (f"PD baseline: the default gains (wn = {first[0]:g} rad/s) are not stable with a gain margin "
                f"when sampled (spectral radius {first[1]:.4g}, {first[2]:.4g} with the gains x {GAIN_MARGIN:g}); "
                f"using wn = {self.bandwidth_rad_s:.4g} rad/s (spectral radius {self.spectral_radius:.6g}; "
                f"{self.margin_spectral_radius:.6g} with the gains x {GAIN_MARGIN:g}); robot.pd_Kp / robot.pd_Kd set others")

    def summary(self) -> dict:
        """For metrics.json: the gains, the rule's ``wn`` and the radii."""
        return {"pd_Kp": self.Kp.tolist(), "pd_Kd": self.Kd.tolist(), "pd_bandwidth_rad_s": self.bandwidth_rad_s,
                "pd_spectral_radius": self.spectral_radius, "pd_margin_spectral_radius": self.margin_spectral_radius,
                "pd_gain_margin": GAIN_MARGIN if self.bandwidth_rad_s is not None else None,
                "pd_bandwidths_refused": [list(entry) for entry in self.tried]}


def sampled_pd_loop(Phi: np.ndarray, Gamma: np.ndarray, Kp: np.ndarray, Kd: np.ndarray) -> np.ndarray:
    """``Phi - Gamma [diag(Kp) diag(Kd)]`` (2n, 2n): the PD loop on the ZOH model (states [q; q_dot])."""
    return np.asarray(Phi) - np.asarray(Gamma) @ np.hstack([np.diag(Kp), np.diag(Kd)])


def default_pd_gains(mass_diagonal, Phi, Gamma, bandwidth_rad_s: float = BANDWIDTH_RAD_S,
                     damping: float = DAMPING_RATIO) -> PdGains:
    """The rule's gains from ``M_ii(q0)`` (n,), with ``wn`` lowered from ``bandwidth_rad_s`` until the
    sampled loop on (``Phi``, ``Gamma``) is stable with the gain margin (module docstring)."""
    diagonal = np.asarray(mass_diagonal, dtype=float)
    tried = []
    wn = float(bandwidth_rad_s)
    while wn >= MIN_BANDWIDTH_RAD_S * (1.0 - 1e-12):
        Kp, Kd = diagonal * wn ** 2, 2.0 * damping * wn * diagonal
        radius = spectral_radius(sampled_pd_loop(Phi, Gamma, Kp, Kd))
        margin = spectral_radius(sampled_pd_loop(Phi, Gamma, GAIN_MARGIN * Kp, GAIN_MARGIN * Kd))
        if radius < 1.0 and margin < 1.0:
            return PdGains(Kp, Kd, wn, radius, margin, tuple(tried))
        tried.append((wn, radius, margin))
        wn *= BANDWIDTH_STEP
    raise ValueError(f"robot.pd_Kp, robot.pd_Kd: no default PD gains are stable with a gain margin when sampled "
                     f"(wn from {bandwidth_rad_s:g} down to {MIN_BANDWIDTH_RAD_S:g} rad/s, spectral radius "
                     f"{tried[0][1]:.4g} .. {tried[-1][1]:.4g}); give robot.pd_Kp and robot.pd_Kd")


def given_pd_gains(Kp, Kd, Phi, Gamma) -> PdGains:
    """Gains from the configuration, checked: the sampled loop must be stable (ValueError naming them)."""
    Kp, Kd = np.asarray(Kp, dtype=float), np.asarray(Kd, dtype=float)
    radius = spectral_radius(sampled_pd_loop(Phi, Gamma, Kp, Kd))
    if not radius < 1.0:
        raise ValueError(f"robot.pd_Kp, robot.pd_Kd: the PD loop sampled is unstable on the nominal model "
                         f"(spectral radius {radius:.4f} >= 1)")
    return PdGains(Kp, Kd, None, radius)
