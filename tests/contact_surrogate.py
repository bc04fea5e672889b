"""A numpy stand-in for the arm in contact (tests only): the tip follows the commanded reference with
the lag of a joint-space loop, ``x(k+1) = 0.63 c(k) - 0.48 c(k-1) + 1.25 x(k) - 0.40 x(k-1)`` (unit DC
gain; c(k) = the reference for x(k+1)), and the sensor returns the force of a Kelvin-Voigt element
averaged over the sample for linear motion, ``-(Ce (x(k+1) - x(k)) / T + Ke (x(k) + x(k+1)) / 2)``."""
from __future__ import annotations

import numpy as np


def lagging_arm_transitions(Ce: float, Ke: float, T: float, commands: np.ndarray, noise_std: float = 0.0,
                            seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(x (N+1,), averaged force (N,)) for the commanded references c(0..N-1)."""
    rng = np.random.default_rng(seed)
    n = len(commands)
    x = np.zeros(n + 1)
    previous_x, previous_c = 0.0, 0.0
    for k in range(n):
        x[k + 1] = 0.63 * commands[k] - 0.48 * previous_c + 1.25 * x[k] - 0.40 * previous_x
        previous_x, previous_c = x[k], commands[k]
    u = np.diff(x)
    force = -(Ce * u / T + Ke * (x[:-1] + x[1:]) / 2.0) + noise_std * rng.standard_normal(n)
    return x, force
