"""Contact-mode settings: :class:`ContactConfig` (the ``contact`` section of a scenario file), the force
models and sources it chooses from, and the learned axes' names (:func:`check_axes`).
"""
from __future__ import annotations

from dataclasses import dataclass

from systems.validation import (require_choice, require_finite, require_in_interval, require_int, require_nonnegative,
                                require_positive)

FORCE_MODELS = ("fitted", "measured")
FORCE_SOURCES = ("sensor", "joint_torque")
AXIS_NAMES = ("x", "y", "z")


def check_axes(axes) -> tuple[str, ...]:
    """``contact.axes`` as a tuple of distinct names from x, y, z in world order (ValueError naming the field)."""
    if isinstance(axes, str):
        axes = (axes,)
    values = tuple(axes)
    if not values or any(a not in AXIS_NAMES for a in values) or len(set(values)) != len(values):
        raise ValueError(f"contact.axes must be distinct names among {list(AXIS_NAMES)}, got {list(values)}")
    return tuple(a for a in AXIS_NAMES if a in values)


@dataclass(frozen=True)
class ContactConfig:
    """Contact-mode settings (``contact.*`` in a scenario file). Units SI; defaults from the studies
    in docs/contact.md. The cost (gamma, S, R) is the scenario's ``learner`` section.

    Learner: ``alpha`` forgetting of the LSTD-Q statistics in (0, 1]; ``warmup_steps`` samples at
    the initial policy ``initial_gain`` = (K1, K2) (default 0: "go to rest", stable);
    ``prior`` c0 (statistics start at I / c0); ``ridge`` relative ridge of the solve;
    ``max_gain_K1`` greedy gains with |K1| >= this are refused (the x loop must contract);
    ``max_rejections`` consecutive refusals (H_aa <= 0 or guard) that stop the run
    (``LearnerDivergedError``); ``max_state`` [m] |x| beyond which the loop is unstable.
    ``force_model``: "fitted" (default) or "measured" (see the module docstring).
    Force fit: memory ``fit_memory_min`` .. ``fit_memory_max`` samples, adapted so that the predicted
    relative std of the fitted motion coefficient stays ``fit_target_rel_std``; ``fit_trend_scale``
    [samples] scales the time trend's tau.
    Exploration: ``exploration_n_sines`` sines log-spaced in [``exploration_f_min_hz``,
    ``exploration_f_max_hz``] (below Nyquist 1/(2T)), RMS ``exploration_rms_m`` [m] times a gain in
    [``exploration_gain_min``, ``exploration_gain_max``] adapted so that the force signal
    |w_u| rms(u) stays ``exploration_force_target_N``; ``exploration_seed`` (phases).
    Reference limits: |xr(k+1) - xr(k)| <= ``max_step_m``, change of that step <= ``max_step_change_m``.
    Sensor: ``force_bias_N`` constant bias added to the measured force (noise and dropouts are the
    scenario's ``faults``). ``include_oracle``: a twin loop with the oracle policy under the same
    exploration (for ``cost_ratio_vs_oracle``). ``calibration_duration`` [s] of the PD run that
    measures the DOB design bounds (when ``dob.wbar``/``dbar`` are not given).
    ``fit_offset``: the force fit has a constant term (with its time trend), an unknown slowly varying
    force offset (the joint-torque estimate's pose-dependent model error) that the cost never sees.
    Robot contact mode only (``diagrams.wiring.robot_contact``): ``axes`` the learned world axes
    (subset of x, y, z; the others hold their set point), ``force_source`` "sensor" or
    "joint_torque" (None: the robot's default), ``frame`` the contact frame (None: the robot's end
    effector). ``feedforward_filter_hz`` [Hz]: first-order low-pass on the measured force before it is
    fed forward to the joint controller (None: fed forward as measured; the learner always reads
    the unfiltered force; docs/contact.md "The force fed forward"). ``reference_filter_hz`` [Hz]:
    the critically damped second-order smoother (``systems.reference.ReferenceSmoother``) between
    the learner's next reference and the IK (None: the IK follows the learner's reference; the
    learner relabels its action with the realized position either way; docs/contact.md).
    """

    alpha: float = 0.95
    warmup_steps: int = 400
    prior: float = 1e12
    ridge: float = 1e-12
    initial_gain: tuple = (0.0, 0.0)
    max_gain_K1: float = 1.0
    max_rejections: int = 2000
    max_state: float = 0.2
    force_model: str = "fitted"
    fit_memory_min: float = 20.0
    fit_memory_max: float = 500.0
    fit_target_rel_std: float = 0.02
    fit_trend_scale: float = 100.0
    exploration_n_sines: int = 8
    exploration_f_min_hz: float = 2.0
    exploration_f_max_hz: float = 20.0
    exploration_rms_m: float = 0.001
    exploration_gain_min: float = 0.3
    exploration_gain_max: float = 4.0
    exploration_force_target_N: float = 0.008
    exploration_seed: int = 0
    max_step_m: float = 0.003
    max_step_change_m: float = 0.001
    force_bias_N: float = 0.0
    include_oracle: bool = True
    calibration_duration: float = 30.0
    fit_offset: bool = False
    axes: tuple[str, ...] | str = ("x", "y", "z")     # names: which ones, checked by check_axes
    force_source: str | None = None
    frame: str | None = None
    feedforward_filter_hz: float | None = None
    reference_filter_hz: float | None = None

    def __post_init__(self) -> None:
        require_in_interval("contact.alpha", self.alpha, 0.0, 1.0, high_open=False)
        require_int("contact.warmup_steps", self.warmup_steps, 0)
        require_positive("contact.prior", self.prior)
        require_nonnegative("contact.ridge", self.ridge)
        gain = require_finite("contact.initial_gain", self.initial_gain)
        if gain.ndim != 1 or gain.size < 2:
            raise ValueError(f"contact.initial_gain must be (K1, K2, ...) with 1 + m entries, got {self.initial_gain}")
        if not abs(gain[0]) < float(self.max_gain_K1):
            raise ValueError(f"contact.initial_gain: K1 must satisfy |K1| < contact.max_gain_K1 = "
                             f"{self.max_gain_K1:g} (a stable initial policy), got {gain[0]:g}")
        object.__setattr__(self, "initial_gain", tuple(float(v) for v in gain))
        require_positive("contact.max_gain_K1", self.max_gain_K1)
        require_int("contact.max_rejections", self.max_rejections, 1)
        require_positive("contact.max_state", self.max_state)
        require_choice("contact.force_model", self.force_model, FORCE_MODELS)
        require_positive("contact.fit_memory_min", self.fit_memory_min)
        if not 1.0 < float(self.fit_memory_min) <= float(self.fit_memory_max):
            raise ValueError(f"contact.fit_memory_max must be >= contact.fit_memory_min > 1, got "
                             f"{self.fit_memory_min:g} .. {self.fit_memory_max:g}")
        require_positive("contact.fit_target_rel_std", self.fit_target_rel_std)
        require_positive("contact.fit_trend_scale", self.fit_trend_scale)
        require_int("contact.exploration_n_sines", self.exploration_n_sines, 1)
        require_positive("contact.exploration_f_min_hz", self.exploration_f_min_hz)
        if not float(self.exploration_f_max_hz) >= float(self.exploration_f_min_hz):
            raise ValueError(f"contact.exploration_f_max_hz must be >= contact.exploration_f_min_hz "
                             f"({self.exploration_f_min_hz:g}), got {self.exploration_f_max_hz:g}")
        require_nonnegative("contact.exploration_rms_m", self.exploration_rms_m)
        require_positive("contact.exploration_gain_min", self.exploration_gain_min)
        if not float(self.exploration_gain_max) >= float(self.exploration_gain_min):
            raise ValueError(f"contact.exploration_gain_max must be >= contact.exploration_gain_min "
                             f"({self.exploration_gain_min:g}), got {self.exploration_gain_max:g}")
        require_positive("contact.exploration_force_target_N", self.exploration_force_target_N)
        require_int("contact.exploration_seed", self.exploration_seed, 0)
        require_positive("contact.max_step_m", self.max_step_m)
        require_positive("contact.max_step_change_m", self.max_step_change_m)
        require_finite("contact.force_bias_N", self.force_bias_N)
        if not isinstance(self.include_oracle, bool):
            raise TypeError(f"contact.include_oracle must be true or false, got {self.include_oracle!r}")
        require_positive("contact.calibration_duration", self.calibration_duration)
        if not isinstance(self.fit_offset, bool):
            raise TypeError(f"contact.fit_offset must be true or false, got {self.fit_offset!r}")
        object.__setattr__(self, "axes", check_axes(self.axes))
        for name in ("feedforward_filter_hz", "reference_filter_hz"):
            if getattr(self, name) is not None:
                require_positive(f"contact.{name}", getattr(self, name))
        if self.force_source is not None:
            require_choice("contact.force_source", self.force_source, FORCE_SOURCES)
        if self.frame is not None and not (isinstance(self.frame, str) and self.frame):
            raise ValueError(f"contact.frame must be a frame name of the robot model, got {self.frame!r}")

    def check_sample_period(self, T: float) -> None:
        """Raise when the exploration band is not below the Nyquist frequency 1/(2T)."""
        nyquist = 0.5 / float(T)
        if not float(self.exploration_f_max_hz) < nyquist:
            raise ValueError(f"contact.exploration_f_max_hz must be below the Nyquist frequency 1/(2T) = "
                             f"{nyquist:g} Hz, got {self.exploration_f_max_hz:g}")
        for name in ("feedforward_filter_hz", "reference_filter_hz"):
            value = getattr(self, name)
            if value is not None and not float(value) < nyquist:
                raise ValueError(f"contact.{name} must be below the Nyquist frequency 1/(2T) = {nyquist:g} Hz, "
                                 f"got {value:g}")


__all__ = ["AXIS_NAMES", "FORCE_MODELS", "FORCE_SOURCES", "ContactConfig", "check_axes"]
