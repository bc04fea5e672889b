"""Exploration and reference limits of contact mode: the exploration of the position reference
(:class:`ContactExploration`, a unit-RMS sum of sines from :class:`systems.qlearning.ExplorationSignal`
with a gain adapted to the force signal) and the rate limits of the next reference (:func:`limit_reference`).
"""
from __future__ import annotations

import math

import numpy as np

from systems.contact_learning.config import ContactConfig
from systems.qlearning.config import ExplorationConfig
from systems.qlearning.exploration import ExplorationSignal


class ContactExploration:
    """Exploration of the position reference: ``e(k) = rms g(k) s(k)`` per axis, s a unit-RMS sum of
    sines (:class:`systems.qlearning.ExplorationSignal`, kind "sines"), g in [g_min, g_max] adapted
    so that the force signal |w_u| rms(u) stays at the target (more exploration where the force
    barely depends on the motion). Gain state per axis: [g, mean u^2]."""

    state_size = 2

    def __init__(self, config: ContactConfig, T: float, n_axes: int):
        config.check_sample_period(T)
        self.config = config
        self.signal = ExplorationSignal(ExplorationConfig(
            kind="sines", seed=config.exploration_seed, n_sines=config.exploration_n_sines,
            f_min_hz=config.exploration_f_min_hz, f_max_hz=config.exploration_f_max_hz, sample_period=T,
            std=config.exploration_rms_m), n_axes)

    def initial_state(self) -> np.ndarray:
        return np.array([1.0, self.config.exploration_rms_m ** 2])

    def values(self, k: int, gains) -> np.ndarray:
        """e(k) per axis [m] for the per-axis gains g."""
        return self.config.exploration_rms_m * np.asarray(gains, float) * self.signal.unit(k)

    def update(self, state: np.ndarray, u: float, w_u: float, memory: float = 100.0) -> np.ndarray:
        config = self.config
        g, mean_u2 = float(state[0]), float(state[1])
        lam = 1.0 - 1.0 / memory
        mean_u2 = lam * mean_u2 + (1.0 - lam) * float(u) * float(u)
        signal = abs(float(w_u)) * math.sqrt(mean_u2)
        if signal > 0 and math.isfinite(signal):
            step = 0.01 * min(max(math.log(config.exploration_force_target_N / signal), -1.0), 1.0)
            g = min(max(g * math.exp(step), config.exploration_gain_min), config.exploration_gain_max)
        return np.array([g, mean_u2])


def limit_reference(previous: float, previous_step: float, target: float, max_step: float,
                    max_step_change: float) -> float:
    """Next reference from ``target`` with |step| <= max_step and |step - previous_step| <=
    max_step_change (the oracle's start-up step would ask ~20 N m of feed-forward otherwise)."""
    step = float(target) - float(previous)
    step = min(max(step, previous_step - max_step_change), previous_step + max_step_change)
    step = min(max(step, -max_step), max_step)
    new = float(previous) + step
    while abs(new - float(previous)) > max_step:   # round-off of the sum: stay within the limit exactly
        new = math.nextafter(new, float(previous))
    return new


__all__ = ["ContactExploration", "limit_reference"]
