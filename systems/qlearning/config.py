"""Configuration of the per-axis Q-learning (:class:`LearnerConfig`) and of its exploration
(:class:`ExplorationConfig`): frozen, validated dataclasses (the ``learner`` and ``exploration`` sections
of a scenario file). The methods and the exploration kinds are described in :mod:`systems.qlearning`.
"""
from __future__ import annotations

import json
import math
import numbers
from dataclasses import dataclass

import numpy as np

from systems.validation import (
    as_float_array,
    require_choice,
    require_finite,
    require_in_interval,
    require_int,
    require_nonnegative,
    require_positive,
)

METHODS = ("lstdq", "vi_stat", "paper", "fixed")
MEMORY_KINDS = ("fixed", "adaptive")
EXPLORATION_KINDS = ("scheduled", "white", "sines", "none")


def _described(value: object) -> str:
    """How a configuration value is shown in a refusal: ``the string "0.8"``, ``the boolean true``, ``None``."""
    if isinstance(value, str):
        return f"the string {json.dumps(value)}"
    if isinstance(value, bool):
        return f"the boolean {'true' if value else 'false'}"
    return repr(value)


@dataclass(frozen=True)
class EnvironmentGuess:
    """The environment a constant impedance is designed for (``learner.fixed_design``, docs/adaptation_study.md):
    stiffness ``Ke`` [N/m] >= 0 and damping ``Ce`` [N s/m] > 0 of a frozen Kelvin-Voigt medium (eq. 1)."""

    Ke: float
    Ce: float

    def __post_init__(self) -> None:
        for name in ("Ke", "Ce"):
            value = getattr(self, name)
            if not isinstance(value, numbers.Real) or isinstance(value, (bool, np.bool_)):
                raise TypeError(f"fixed_design.{name}: expected a number, got {_described(value)}")
            low_ok = float(value) > 0.0 if name == "Ce" else float(value) >= 0.0
            if not (math.isfinite(float(value)) and low_ok):
                raise ValueError(f"fixed_design.{name}: expected a finite number {'>' if name == 'Ce' else '>='} 0, "
                                 f"got {float(value):g}")
            object.__setattr__(self, name, float(value))

    @classmethod
    def from_value(cls, value: object) -> "EnvironmentGuess":
        """An :class:`EnvironmentGuess` from itself or from a mapping with exactly the keys ``Ke`` and ``Ce``."""
        if isinstance(value, cls):
            return value
        if not isinstance(value, dict):
            raise TypeError(f'fixed_design: expected an object {{"Ke": N/m, "Ce": N s/m}}, got {_described(value)}')
        unknown = sorted(set(value) - {"Ke", "Ce"}, key=str)
        if unknown:
            raise ValueError(f"fixed_design: unknown key {unknown[0]!r}; expected exactly the keys Ke and Ce")
        missing = [name for name in ("Ke", "Ce") if name not in value]
        if missing:
            raise ValueError(f"fixed_design.{missing[0]}: missing; expected exactly the keys Ke and Ce")
        return cls(value["Ke"], value["Ce"])


@dataclass(frozen=True)
class LearnerConfig:
    """Q-learning settings for one axis. Defaults tuned in ``scripts/study_exploration.py`` and
    ``scripts/study_environments.py``.

    method: "lstdq" (default), "vi_stat", "paper" (see the module docstring) or "fixed": no learning, a
        constant impedance (the baseline a user of a fixed-gain impedance controller has;
        docs/adaptation_study.md): ``fixed_gain`` as given, or the frozen-time LQR gain of the
        environment guess ``fixed_design`` (with this section's gamma, S, R). The run's exploration
        is kept, so the run compares with the LQR twin / oracle under the same exploration
        (``exploration.kind = "none"``, ``contact.exploration_rms_m = 0`` switch it off).
    fixed_gain: method "fixed": the constant gain in the mode's own convention, 1 + m values: the
        cascade's Lbar with ``fe = -Lbar eta`` (like ``initial_gain``), contact mode's K with the
        next position ``a = K eta`` (like ``contact.initial_gain``).
    fixed_design: method "fixed": ``{"Ke": N/m, "Ce": N s/m}``, the environment the gain is
        designed for (:class:`EnvironmentGuess`; exclusive with ``fixed_gain``).
    gamma: discount in (0, 1) (erratum E2).
    S, R: tracking and force weights of eq. (9), S >= 0, R > 0.
    alpha: forgetting factor of the statistics / of the paper's EWRLS (eq. 34), in (0, 1]
        (lstdq / vi_stat: with ``memory="fixed"`` only).
    soft_update: low-pass of the policy, ``L <- soft L + (1 - soft) L_greedy``, in [0, 1)
        (lstdq / vi_stat with ``memory="fixed"``; the paper method applies the greedy gain
        directly, eq. 27).
    prior: c0 > 0. lstdq / vi_stat: the statistics start at ``G = I / c0`` (forgotten like the
        data, so it only matters for the first ~100 samples). G is in the SI units of the features
        (m^2, m N, N^2 products: ~1e-6 .. 1e-10 here), so c0 must be large: 1e12 (a weak prior);
        c0 = 1e4 .. 1e8 dominates the data during the warm-up and the first greedy gains
        destabilise the loop (measured). paper: initial covariance ``N(0) = c0 I`` and the reset
        value of eq. (38).
    warmup_steps: samples before the first policy change (the initial gain is applied meanwhile).
    covariance_cap: > 0 (inf allowed). lstdq / vi_stat: ridge ``mean(diag(M)) / cap`` added to
        the diagonal of the solved matrix M (the implied covariance is capped at ``cap`` times
        its natural scale; keeps the solve defined when the excitation stops). 1e12 leaves the
        solution unbiased; 1e8 biased the gain by ~1.6 % (measured).
    paper_reset_threshold: eq. (38): ``N <- c0 I`` when ``lambda_min(N) <= threshold`` (>= 0).
    paper_trace_cap: paper method only, not in the paper: also reset when ``trace(N) > cap``
        (default inf: as printed).
    initial_gain: L0, shape (1 + m,), default zeros (stable since Ae < 1, docs/theory.md §4 "Initial policy").
    max_gain: |L| above this is reported by :meth:`AxisLearner.diverged`.
    max_state: |x| [m] above this marks the learned loop as unstable (:meth:`AxisLearner.diverged`).
    max_rejections: consecutive samples whose candidate gain was refused (H_uu <= 0 or the minimised
        Q-function not positive) after which :meth:`AxisLearner.diverged` reports the learner stuck.
        Only excited samples count (applied force != the policy's force): without exploration the
        Q-function is not identifiable, the learner holds its gain and that is not a divergence.
    evaluate: policy whose Q-function LSTD-Q evaluates: "applied" (default: the low-passed gain
        actually in the loop, soft policy iteration; it is stabilising, so its Q-function exists)
        or "greedy" (the last accepted greedy gain). With the acceptance guard (H_uu > 0 and a
        positive semidefinite minimised Q) both give the same errors on the paper environment
        (docs/exploration_study.md); without the guard both lost the loop at start-up.
    memory: "adaptive" (default, lstdq / vi_stat; docs/environment_study.md): the forgetting factor
        and the soft-update factor follow the measured drift of the applied gain,
        ``factor = 1 - rho / lag_target`` (rho: relative drift per sample, from two low-passes of L
        with time constants ``drift_windows`` = (fast, slow) samples), alpha clipped to
        [alpha_min, alpha_max] and soft to [soft_min, soft_max]: short memory where the optimal gain
        moves, long memory (robust to poorly conditioned windows) where it does not. "fixed": the
        constant ``alpha`` and ``soft_update`` (the behaviour before the adaptive memory).
    step_clip: the policy step ``L_greedy - L`` is clipped to ``step_clip`` times its running RMS
        (time constant ``spread_window`` samples): isolated outliers of the greedy gain (a poorly
        conditioned window) move L little; inf disables the clip.
    trend_gain: the low-pass of the policy is Holt's linear filter: L also follows its own drift
        per sample (trend), updated by ``trend_gain`` times the step, which removes the low-pass's lag
        on a steadily moving optimum; 0 gives the plain low-pass. The trend starts after
        ``warmup_steps + 2 drift_windows[1]`` samples (not fitted to the start-up transient from L0).
    """

    method: str = "lstdq"
    gamma: float = 0.99
    S: float = 1.0
    R: float = 0.2
    alpha: float = 0.88
    soft_update: float = 0.95
    prior: float = 1e12
    warmup_steps: int = 20
    covariance_cap: float = 1e12
    paper_reset_threshold: float = 1e-10
    paper_trace_cap: float = math.inf
    initial_gain: tuple[float, ...] | None = None
    max_gain: float = 1e3
    max_state: float = 10.0
    max_rejections: int = 2000
    evaluate: str = "applied"
    memory: str = "adaptive"
    alpha_min: float = 0.85
    alpha_max: float = 0.95
    soft_min: float = 0.95
    soft_max: float = 0.98
    drift_windows: tuple[float, float] = (30.0, 150.0)
    lag_target: float = 1e-3
    step_clip: float = 2.0
    spread_window: float = 50.0
    trend_gain: float = 0.03
    fixed_gain: tuple[float, ...] | None = None
    fixed_design: EnvironmentGuess | None = None

    def __post_init__(self) -> None:
        require_choice("method", self.method, METHODS)
        self._check_fixed()
        self._check_adaptive_memory()
        require_choice("evaluate", self.evaluate, ("applied", "greedy"))
        require_in_interval("gamma", self.gamma, 0.0, 1.0)
        require_nonnegative("S", self.S)
        require_positive("R", self.R)
        require_in_interval("alpha", self.alpha, 0.0, 1.0, high_open=False)
        require_in_interval("soft_update", self.soft_update, 0.0, 1.0, low_open=False)
        require_positive("prior", self.prior)
        require_int("warmup_steps", self.warmup_steps, 0)
        require_int("max_rejections", self.max_rejections, 1)
        cap = as_float_array("covariance_cap", self.covariance_cap)
        if cap.shape != () or not cap > 0 or math.isnan(float(cap)):
            raise ValueError(f"covariance_cap must be a scalar > 0 (inf allowed), got {self.covariance_cap}")
        require_nonnegative("paper_reset_threshold", self.paper_reset_threshold)
        trace_cap = as_float_array("paper_trace_cap", self.paper_trace_cap)
        if trace_cap.shape != () or not trace_cap > 0 or math.isnan(float(trace_cap)):
            raise ValueError(f"paper_trace_cap must be a scalar > 0 (inf allowed), got {self.paper_trace_cap}")
        require_positive("max_gain", self.max_gain)
        require_positive("max_state", self.max_state)
        for name in ("gamma", "S", "R", "alpha", "soft_update", "prior", "paper_reset_threshold", "max_gain",
                     "max_state"):
            if np.asarray(getattr(self, name)).shape != ():
                raise ValueError(f"{name} must be a scalar, got {getattr(self, name)!r}")
        if self.initial_gain is not None:
            gain = require_finite("initial_gain", self.initial_gain)
            if gain.ndim != 1:
                raise ValueError(f"initial_gain must be a 1-D tuple (1 + m values), got shape {gain.shape}")
            object.__setattr__(self, "initial_gain", tuple(float(v) for v in gain))

    def _check_fixed(self) -> None:
        """``fixed_gain`` / ``fixed_design``: exactly one with method "fixed", neither otherwise."""
        given = [name for name in ("fixed_gain", "fixed_design") if getattr(self, name) is not None]
        if self.method != "fixed":
            if given:
                raise ValueError(f"{given[0]} is only used by method 'fixed', got method {self.method!r}")
            return
        if not given:
            raise ValueError('method \'fixed\' needs fixed_gain (the constant gain) or fixed_design '
                             '({"Ke": N/m, "Ce": N s/m}, the environment it is designed for), got neither')
        if len(given) == 2:
            raise ValueError("fixed_gain and fixed_design are exclusive (a given gain or a designed one), got both")
        if self.fixed_design is not None:
            object.__setattr__(self, "fixed_design", EnvironmentGuess.from_value(self.fixed_design))
            return
        gain = require_finite("fixed_gain", self.fixed_gain)
        if gain.ndim != 1 or gain.size < 2:
            raise ValueError(f"fixed_gain must be a list of 1 + m numbers, got {self.fixed_gain!r}")
        object.__setattr__(self, "fixed_gain", tuple(float(v) for v in gain))

    def _check_adaptive_memory(self) -> None:
        require_choice("memory", self.memory, MEMORY_KINDS)
        for low, high in (("alpha_min", "alpha_max"), ("soft_min", "soft_max")):
            require_in_interval(low, getattr(self, low), 0.0, 1.0)
            require_in_interval(high, getattr(self, high), 0.0, 1.0)
            if getattr(self, high) < getattr(self, low):
                raise ValueError(f"{high} must be >= {low} ({getattr(self, low):g}), got {getattr(self, high):g}")
        windows = require_finite("drift_windows", self.drift_windows)
        if windows.shape != (2,) or not 1.0 <= windows[0] < windows[1]:
            raise ValueError(f"drift_windows must be (fast, slow) with 1 <= fast < slow, got {self.drift_windows}")
        object.__setattr__(self, "drift_windows", (float(windows[0]), float(windows[1])))
        require_positive("lag_target", self.lag_target)
        step_clip = as_float_array("step_clip", self.step_clip)
        if step_clip.shape != () or not step_clip > 0 or math.isnan(float(step_clip)):
            raise ValueError(f"step_clip must be a scalar > 0 (inf allowed), got {self.step_clip}")
        require_in_interval("spread_window", self.spread_window, 1.0, math.inf, low_open=False)
        require_in_interval("trend_gain", self.trend_gain, 0.0, 1.0, low_open=False, high_open=True)


@dataclass(frozen=True)
class ExplorationConfig:
    """Exploration force ``e(k) = a(k) u(k)`` added to the policy (docs/theory.md §4).

    kind: "scheduled" (default): u = w uniform in [-1, 1], ``a = target_step_m / |Be_hat|`` with
        Be_hat from a forgetting RLS fit of the measured x(k+1) on [x(k), fe(k), 1], clipped to
        [min_amplitude, max_amplitude]; "white": uniform w with fixed RMS ``std``; "sines": sum of
        ``n_sines`` sines (log-spaced in [f_min_hz, f_max_hz], random phases) with RMS ``std``;
        "none": no exploration.
    seed: seed of the exploration sequence (values depend only on (seed, k)).
    target_step_m: J, the position step per sample that the exploration aims at [m].
    min_amplitude, max_amplitude: clip of a(k) [N].
    rls_forgetting: forgetting of the Be_hat fit, in (0, 1].
    rls_prior: initial covariance of the Be_hat fit (> 0).
    rls_warmup_steps: samples at min_amplitude before a(k) follows Be_hat.
    std: RMS [N] for "white" / "sines".
    """

    kind: str = "scheduled"
    seed: int = 0
    target_step_m: float = 0.002
    min_amplitude: float = 0.001
    max_amplitude: float = 0.2
    rls_forgetting: float = 0.95
    rls_prior: float = 1e6
    rls_warmup_steps: int = 10
    std: float = 0.02
    n_sines: int = 20
    f_min_hz: float = 0.2
    f_max_hz: float = 10.0
    sample_period: float = 0.01

    def __post_init__(self) -> None:
        require_choice("kind", self.kind, EXPLORATION_KINDS)
        require_int("seed", self.seed, 0)
        require_positive("target_step_m", self.target_step_m)
        require_positive("min_amplitude", self.min_amplitude)
        require_positive("max_amplitude", self.max_amplitude)
        if self.max_amplitude < self.min_amplitude:
            raise ValueError(
                f"max_amplitude must be >= min_amplitude ({self.min_amplitude:g}), got {self.max_amplitude:g}"
            )
        require_in_interval("rls_forgetting", self.rls_forgetting, 0.0, 1.0, high_open=False)
        require_positive("rls_prior", self.rls_prior)
        require_int("rls_warmup_steps", self.rls_warmup_steps, 0)
        require_nonnegative("std", self.std)
        require_int("n_sines", self.n_sines, 1)
        require_positive("f_min_hz", self.f_min_hz)
        require_positive("sample_period", self.sample_period)
        require_positive("f_max_hz", self.f_max_hz)
        if self.f_max_hz < self.f_min_hz:
            raise ValueError(f"f_max_hz must be >= f_min_hz ({self.f_min_hz:g}), got {self.f_max_hz:g}")

__all__ = ["EXPLORATION_KINDS", "METHODS", "MEMORY_KINDS", "EnvironmentGuess", "ExplorationConfig", "LearnerConfig"]
