"""Desired-trajectory exosystem, eq. (7): ``sigma(k+1) = Wd sigma(k)``, ``xd(k) = Ud sigma(k)``.

One exosystem of dimension m per Cartesian axis (the same ``Wd``, ``Ud`` on every axis, its own
``sigma(0)``). The paper's default is ``Wd = Ud = 1`` (a constant set point); a 2x2 rotation gives
a sine. ``sigma(0)`` must be nonzero on every learned axis: with ``sigma_i = 0`` the regressors of
that axis vanish and the learner's statistics become singular (docs/theory.md §3).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LinearSystem, MatrixGain

from systems.linalg import spectral_radius
from systems.validation import as_tuple, require_finite, require_positive, require_square


@dataclass(frozen=True)
class ExosystemConfig:
    """``Wd`` (m x m), ``Ud`` (1 x m), ``sigma0`` (n_axes x m) [m]. Paper default: m = 1."""

    Wd: tuple = ((1.0,),)
    Ud: tuple = ((1.0,),)
    sigma0: tuple = ((0.05,), (0.05,))

    def __post_init__(self) -> None:
        Wd = require_square("exosystem.Wd", np.atleast_2d(np.asarray(self.Wd, dtype=float)))
        m = Wd.shape[0]
        Ud = require_finite("exosystem.Ud", np.atleast_2d(np.asarray(self.Ud, dtype=float)))
        if Ud.shape != (1, m):
            raise ValueError(f"exosystem.Ud must have shape (1, {m}) to match Wd, got shape {Ud.shape}")
        sigma0 = require_finite("exosystem.sigma0", np.atleast_2d(np.asarray(self.sigma0, dtype=float)))
        if sigma0.shape[1] != m:
            raise ValueError(f"exosystem.sigma0 must have shape (n_axes, {m}), got shape {sigma0.shape}")
        if np.any(np.all(sigma0 == 0.0, axis=1)):
            raise ValueError(f"exosystem.sigma0 must be nonzero on every axis (zero set point makes the "
                             f"learner's regressors vanish), got {sigma0.tolist()}")
        radius = spectral_radius(Wd)
        if radius > 1.0 + 1e-9:
            raise ValueError("exosystem.Wd must not be unstable (spectral radius <= 1: the desired trajectory is "
                             f"bounded, Assumption 3.2), got spectral radius {radius:.4g}")
        object.__setattr__(self, "Wd", as_tuple(Wd))
        object.__setattr__(self, "Ud", as_tuple(Ud))
        object.__setattr__(self, "sigma0", as_tuple(sigma0))

    @property
    def m(self) -> int:
        return len(self.Wd)

    @property
    def n_axes(self) -> int:
        return len(self.sigma0)

    @property
    def Wd_matrix(self) -> np.ndarray:
        return np.array(self.Wd, dtype=float)

    @property
    def Ud_matrix(self) -> np.ndarray:
        return np.array(self.Ud, dtype=float)

    @staticmethod
    def sine(amplitude: float, frequency_hz: float, T: float, n_axes: int = 2) -> "ExosystemConfig":
        """``xd(k) = amplitude sin(2 pi f k T)`` on every axis: a pure rotation, m = 2.

        A constant offset (m = 3, rotation + 1) is *not* offered: then sigma1^2 + sigma2^2 is
        constant, the quadratic features of sigma are linearly dependent, the sigma-sigma block of
        the Q-function is not identifiable and the learner refuses every candidate gain.
        """
        require_positive("frequency_hz", frequency_hz)
        w = 2.0 * np.pi * frequency_hz * T
        Wd = np.array([[np.cos(w), np.sin(w)], [-np.sin(w), np.cos(w)]])
        return ExosystemConfig(Wd=as_tuple(Wd), Ud=((1.0, 0.0),),
                               sigma0=tuple((0.0, float(amplitude)) for _ in range(n_axes)))


class ReferenceExosystem(Diagram):
    """Discrete exosystem block (period ``T``), a Drake ``LinearSystem``: state sigma (n_axes m),
    ``sigma(k+1) = blkdiag(Wd, ..., Wd) sigma(k)`` (eq. 7), no input. Outputs ``sigma`` (n_axes m,
    the state) and ``desired_position`` xd = Ud sigma per axis (n_axes, a ``MatrixGain``).

    No Python runs per tick (docs/performance.md). With m = 1 the update is one product per axis,
    the same value as the former Python block.
    """

    def __init__(self, config: ExosystemConfig | None = None, T: float = 0.01):
        super().__init__()
        self.config = config if config is not None else ExosystemConfig()
        self.T = float(require_positive("T", T))
        n, m = self.config.n_axes, self.config.m
        self.n_axes, self.m = n, m
        per_axis = np.eye(n)
        builder = DiagramBuilder()
        self.dynamics = builder.AddNamedSystem("sigma_dynamics", LinearSystem(
            np.kron(per_axis, self.config.Wd_matrix), np.zeros((n * m, 0)), np.eye(n * m), np.zeros((n * m, 0)),
            self.T))
        self.dynamics.configure_default_state(np.array(self.config.sigma0, dtype=float).reshape(-1))
        desired = builder.AddNamedSystem("desired_position", MatrixGain(np.kron(per_axis, self.config.Ud_matrix)))
        builder.Connect(self.dynamics.get_output_port(), desired.get_input_port())
        builder.ExportOutput(self.dynamics.get_output_port(), "sigma")
        builder.ExportOutput(desired.get_output_port(), "desired_position")
        builder.BuildInto(self)
