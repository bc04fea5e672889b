"""The scenario's configuration: frozen, validated dataclasses nested by block, and their dict form.

:class:`ScenarioConfig` holds one section per block (:class:`EnvironmentConfig`, :class:`DobConfig`,
:class:`DisturbanceConfig`, :class:`PdConfig`, :class:`FaultConfig`, :class:`HardwareConfig` here; the
learners', the arm's and the robot's sections from ``systems/``); each checks its own values in
``__post_init__`` (``ValueError`` naming the field). Reading them from a file is
:mod:`diagrams.config.loader` / :mod:`diagrams.config.files`; :func:`config_to_dict` gives every
effective parameter (for metrics.json).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from systems.arm import ArmParameters, forward_kinematics
from systems.contact_learning import ContactConfig
from systems.environment import AlternatingProfile, ConstantProfile, Profile, SinusoidProfile, StepProfile
from systems.exosystem import ExosystemConfig
from systems.qlearning import ExplorationConfig, LearnerConfig
from systems.robot import RobotConfig
from systems.validation import require_choice, require_finite, require_nonnegative, require_positive

PAPER_PERIOD_STEPS = 2.0 * math.pi / 5e-4  # eq. (69): one period of Ce(k), in samples
DOB_PRESETS = ("arm", "paper")


@dataclass(frozen=True)
class EnvironmentConfig:
    """Environment profile (eq. 1, 69) and frame.

    ``kind``: ``"sinusoid"`` (eq. 69: Ce(k) = Ce_offset + Ce_amplitude sin(Ce_rate k), Ce_rate in rad
    per sample), ``"constant"`` (Ce = Ce_offset), ``"step"`` (Ce_offset, Ke -> Ce_after, Ke_after
    at sample ``step_k``) or ``"alternating"`` (a tool moving between two materials: Ce_offset, Ke and
    Ce_after, Ke_after in turn, ``step_k`` samples each; docs/adaptation_study.md). ``p_rest``: the environment's rest point in world x-y [m]; ``None`` means
    the arm's tip at q(0) (docs/theory.md §1-2). ``x0``: initial environment coordinate [m].
    """

    kind: str = "sinusoid"
    Ke: float = 0.4
    Ce_offset: float = 0.11
    Ce_amplitude: float = 0.1
    Ce_rate: float = 5e-4
    step_k: int = 12566
    Ce_after: float = 0.11
    Ke_after: float = 1.2
    p_rest: tuple | None = None
    x0: tuple = (0.0, 0.0)

    def __post_init__(self) -> None:
        require_choice("environment.kind", self.kind, ("sinusoid", "constant", "step", "alternating"))
        require_finite("environment.x0", self.x0)
        if self.p_rest is not None:
            p = require_finite("environment.p_rest", self.p_rest)
            if p.shape != (2,):
                raise ValueError(f"environment.p_rest must have shape (2,), got shape {p.shape}")
        self.profile()  # validates the profile's own parameters

    def profile(self) -> Profile:
        if self.kind == "sinusoid":
            return SinusoidProfile(self.Ce_offset, self.Ce_amplitude, self.Ce_rate, self.Ke)
        if self.kind == "constant":
            return ConstantProfile(self.Ce_offset, self.Ke)
        if self.kind == "alternating":
            return AlternatingProfile(self.step_k, self.Ce_offset, self.Ke, self.Ce_after, self.Ke_after)
        return StepProfile(self.step_k, self.Ce_offset, self.Ke, self.Ce_after, self.Ke_after)


@dataclass(frozen=True)
class DobConfig:
    """Joint-space controller design (docs/theory.md §6, 7).

    ``preset``: ``"arm"`` (default: ZOH of the nominal arm, default disturbance model Wf = I,
    Uf = Gamma_hat, certified LMI design) or ``"paper"``: the paper's printed model and gains
    (``systems.nominal_model.paper_preset``: Phi_hat = 0.1 I4, Gamma_hat = [I2; I2], G_hat, Wf,
    Uf = I4, K1, K2, K3) run as printed on the real arm, without LMI, calibration or certificate.
    They describe no arm (errata E9, E10): a hard case whose outcome is reported, not a design
    (``docs/robustness.md``).
    ``tau_max`` [N m] per-joint saturation of the feedback part. ``wbar`` [N m], ``dbar`` [N m]:
    bounds on the lumped disturbance w and on its change per sample; ``None`` (default) = measured
    on a calibration run of the scenario and inflated by ``margin`` (the bound is only as honest
    as they are, docs/theory.md §7). ``observer_pole``: Wf + K3 Uf = observer_pole I.
    ``wbar_floor``, ``dbar_floor`` [N m]: lower limits of the *measured* design bounds. The lumped
    disturbance depends on the gains designed from it: from a tiny measured bound (a quiet PD
    calibration) the LMI returns a high-gain K1 that amplifies the arm's inertia error, the DOB
    run then measures a much larger w (0.95 N m per sample instead of 0.03 in Monte-Carlo seed 5)
    and the redesign is infeasible. The floors are the magnitudes measured on the default
    scenario (docs/robustness.md); bounds given explicitly (``wbar``, ``dbar``) are not floored.
    ``bound_form``: the bounds of the certificate (docs/certificate.md, "Per-joint bounds"):
    ``"per_joint"`` (|w_i| <= wbar_i, |delta_i| <= dbar_i for every joint, ``margin`` x the last DOB
    calibration run's, and the certificate of the gains over that box), ``"scalar"`` (one bound on
    the 2-norm of w and of delta: the gains' own design, the form before per-joint bounds) or
    ``"auto"`` (default: of those two certificates the one with the smaller bound, chosen before the
    certified run). Either way the gains are designed for the 2-norm bounds (and the floors). Bounds
    given as ``wbar``, ``dbar`` keep the form they are written in: numbers bound the 2-norms, lists
    (one entry per joint) every joint.
    ``rbar`` [rad, rad/s]: bound on |r|, the part of the reference term outside range(Gamma_hat) that
    the feed-forward cannot cancel (docs/certificate.md, hypothesis (b)); ``None`` (default) =
    measured on the calibration episode with the other bounds and inflated by ``margin``; with
    ``wbar`` and ``dbar`` given and ``rbar`` not, the design does not model it and (b) checks it on
    the run. The two-link arm's design takes it as an input (as ``ebar``); the sector design of an
    n-joint arm does not, (b) checks it.
    ``certify_from_s`` [s]: the certificate is claimed from the first sample at or after this time
    at which the state is in the ellipsoid (docs/certificate.md, hypothesis (a)); the calibration
    measures the bounds over the same part of its runs. 0 (default): from the first entry. A start-up
    that no slowly varying disturbance model covers (a contact approach, filters starting from
    rest) is excluded this way, declared before the run.
    """

    preset: str = "arm"
    tau_max: float | tuple = 5.0
    wbar: float | tuple | None = None
    dbar: float | tuple | None = None
    rbar: float | None = None
    margin: float = 1.25
    observer_pole: float = 0.5
    solver: str = "clarabel"
    calibration_duration: float | None = None
    wbar_floor: float = 0.25
    dbar_floor: float = 0.1
    certify_from_s: float = 0.0
    bound_form: str = "auto"

    def __post_init__(self) -> None:
        require_choice("dob.preset", self.preset, DOB_PRESETS)
        require_choice("dob.bound_form", self.bound_form, ("scalar", "per_joint", "auto"))
        if self.wbar is not None and self.dbar is not None and np.ndim(self.wbar) != np.ndim(self.dbar):
            raise ValueError(f"dob.dbar: expected the form of dob.wbar (a number each: 2-norm bounds, or a list each: "
                             f"one bound per joint), got {self.wbar!r} and {self.dbar!r}")
        require_nonnegative("dob.certify_from_s", self.certify_from_s)
        require_nonnegative("dob.wbar_floor", self.wbar_floor)
        require_nonnegative("dob.dbar_floor", self.dbar_floor)
        require_positive("dob.tau_max", self.tau_max)
        if self.wbar is not None:
            require_positive("dob.wbar", self.wbar)
        if self.dbar is not None:
            require_nonnegative("dob.dbar", self.dbar)
        if self.rbar is not None:
            require_nonnegative("dob.rbar", self.rbar)
        if not float(self.margin) >= 1.0:
            raise ValueError(f"dob.margin must be >= 1 (it inflates measured bounds), got {self.margin}")
        if not 0.0 <= float(self.observer_pole) < 1.0:
            raise ValueError(f"dob.observer_pole must be in [0, 1), got {self.observer_pole}")
        require_choice("dob.solver", self.solver, ("clarabel", "csdp", "scs"))
        if self.calibration_duration is not None:
            require_positive("dob.calibration_duration", self.calibration_duration)


@dataclass(frozen=True)
class DisturbanceConfig:
    """External joint torque d(t) = offset + amplitude sin(2 pi frequency t) [N m] per joint,
    added on the plant's applied-generalized-force port (unknown to the controller)."""

    offset: tuple = (0.05, 0.02)
    amplitude: tuple = (0.1, 0.05)
    frequency_hz: float = 0.2

    def __post_init__(self) -> None:
        offset = require_finite("disturbance.offset", self.offset)
        amplitude = require_nonnegative("disturbance.amplitude", self.amplitude)
        if offset.shape != amplitude.shape or offset.ndim != 1:
            raise ValueError(f"disturbance.offset and disturbance.amplitude must be vectors of one entry per "
                             f"joint, got shapes {offset.shape} and {amplitude.shape}")
        require_nonnegative("disturbance.frequency_hz", self.frequency_hz)


@dataclass(frozen=True)
class PdConfig:
    """PD + nominal-gravity baseline gains (docs/theory.md §6: stable when sampled at 100 Hz)."""

    Kp: tuple = (80.0, 25.0)
    Kd: tuple = (3.0, 0.9)

    def __post_init__(self) -> None:
        require_positive("pd.Kp", self.Kp)
        require_nonnegative("pd.Kd", self.Kd)


@dataclass(frozen=True)
class FaultConfig:
    """Faults and hard cases (all off by default).

    ``force_noise_std`` [N] Gaussian noise on the force the controllers measure (the plant gets the
    true force); ``force_dropout_probability`` per sample, the sensor then holds its last value;
    ``payload_mass`` [kg] added as a point mass at the tip of the *true* arm at ``payload_time`` [s]
    (unknown to the controllers); ``seed`` of the sensor sequence.
    """

    force_noise_std: float = 0.0
    force_dropout_probability: float = 0.0
    payload_mass: float = 0.0
    payload_time: float | None = None
    seed: int = 0
    status_stop_at: float | None = None   # [s] the LCM station stops publishing its status (docs/hardware.md)
    status_nan_at: float | None = None    # [s] from then on the station's status has NaN in joint_position
    status_wrong_joints_at: float | None = None   # [s] from then on the status has 6 joints (docs/hardware.md)
    # robot contact mode (diagrams.wiring.robot_contact, docs/contact.md "Physical scale"): noise [N m] of
    # each joint's torque reading per sample in the joint-torque force estimate (contact.force_source
    # "joint_torque"); the robot default is PHYSICAL_CONTACT_DEFAULTS'
    joint_torque_noise_std: float = 0.0

    def __post_init__(self) -> None:
        require_nonnegative("faults.force_noise_std", self.force_noise_std)
        require_nonnegative("faults.joint_torque_noise_std", self.joint_torque_noise_std)
        for name in ("status_stop_at", "status_nan_at", "status_wrong_joints_at"):
            if getattr(self, name) is not None:
                require_nonnegative(f"faults.{name}", getattr(self, name))
        p = float(require_finite("faults.force_dropout_probability", self.force_dropout_probability))
        if not 0.0 <= p < 1.0:
            raise ValueError(f"faults.force_dropout_probability must be in [0, 1), got {p:g}")
        require_nonnegative("faults.payload_mass", self.payload_mass)
        if self.payload_time is not None:
            require_nonnegative("faults.payload_time", self.payload_time)
        if self.payload_mass > 0 and self.payload_time is None:
            raise ValueError("faults.payload_time must be given (seconds) when faults.payload_mass > 0")

    @property
    def sensor_active(self) -> bool:
        return self.force_noise_std > 0 or self.force_dropout_probability > 0


@dataclass(frozen=True)
class HardwareConfig:
    """The Panda boundary over LCM (docs/hardware.md).

    ``status_timeout_s`` [s] a status older than this stops the controller; ``q0_tolerance_rad`` [rad]
    the largest |q - q0| the real-time controller accepts at start; ``first_status_timeout_s`` [s] its
    wait for the first status; ``expire_s`` [s] the driver's ``--expire_sec`` (the station drops older
    commands). ``stop_hold_s`` [s]: after any stop the controller sends the driver's own hold (gravity at
    the last measured q plus joint damping) for this long, then stops publishing so that the driver's
    expiry hold takes over. ``external_torque_sign`` (+1 / -1, ``None``: the robot's entry of
    ``systems.robot_conventions.CONVENTIONS``): the sign of ``joint_torque_external`` in the LCM status
    against Drake's convention, as the controller reads it. Joint limits (the URDF's, checked on every
    status): a stop when q comes within ``position_limit_margin_rad`` [rad] of a position limit or |v|
    exceeds ``velocity_limit_fraction`` of the velocity limit. Contact mode's start-up sign check:
    over the first ``force_sign_check_s`` [s] the force read from the status must oppose the penetration
    (the slope of force on penetration negative on every axis that moved at least
    ``force_sign_min_travel_m`` [m])."""

    status_timeout_s: float = 0.05
    q0_tolerance_rad: float = 0.05
    first_status_timeout_s: float = 30.0
    expire_s: float = 0.05
    stop_hold_s: float = 0.03
    external_torque_sign: int | None = None
    position_limit_margin_rad: float = 0.05
    velocity_limit_fraction: float = 0.9
    force_sign_check_s: float = 1.0
    force_sign_min_travel_m: float = 1e-3

    def __post_init__(self) -> None:
        for name in ("status_timeout_s", "q0_tolerance_rad", "first_status_timeout_s", "expire_s", "stop_hold_s",
                     "force_sign_check_s", "force_sign_min_travel_m"):
            require_positive(f"hardware.{name}", getattr(self, name))
        require_nonnegative("hardware.position_limit_margin_rad", self.position_limit_margin_rad)
        fraction = float(require_finite("hardware.velocity_limit_fraction", self.velocity_limit_fraction))
        if not 0.0 < fraction <= 1.0:
            raise ValueError(f"hardware.velocity_limit_fraction must be in (0, 1], got {fraction:g}")
        if self.external_torque_sign not in (None, 1, -1) or isinstance(self.external_torque_sign, bool):
            raise ValueError(f"hardware.external_torque_sign must be 1, -1 or null (the robot's convention), "
                             f"got {self.external_torque_sign!r}")


# Robot contact mode at physical scale (docs/contact.md "Physical scale"): the defaults a robot in
# contact mode starts from; a scenario's explicit values override them. Medium: Ke = 500 N/m, Ce = 10 +- 8
# N s/m at the paper's rate (foam, rubber, tissue phantoms: 100-5,000 N/m, 1-50 N s/m); set point 6 mm
# (about 3 N); S, R with sqrt(S/R) = 5,000 N/m (the force unit of the paper's weights, sqrt(1/0.2), scaled
# with Ke); the Panda's joint-torque estimate with 0.15 N m of noise per joint (0.27-0.53 N per axis at
# q0, franka_ros issue 404: ~0.5 N) and an offset term in the force fit; exploration force target 1 N;
# initial policy a = sigma (the set point: a constant-stiffness position controller) during the warm-up;
# exploration 0.5-5 Hz (at 2-20 Hz the tip's acceleration times the estimate's unmodelled ~1 kg gives a
# motion-correlated force error of ~13 N std that biases the fit: measured in docs/contact.md).
PHYSICAL_CONTACT_DEFAULTS = {
    "environment": {"Ke": 500.0, "Ce_offset": 10.0, "Ce_amplitude": 8.0, "Ce_rate": 5e-4},
    "learner": {"S": 1.0, "R": 4e-8},
    "exosystem": {"sigma0": [[0.006], [0.006], [0.006]]},
    "contact": {"force_source": "joint_torque", "fit_offset": True, "exploration_force_target_N": 1.0,
                "initial_gain": [0.0, 1.0], "exploration_f_min_hz": 0.5, "exploration_f_max_hz": 3.0,
                "feedforward_filter_hz": 2.0, "reference_filter_hz": 5.0},
    "dob": {"certify_from_s": 1.0},
    "faults": {"joint_torque_noise_std": 0.15},
}


def _true_arm() -> ArmParameters:
    """Default true arm: link 2 mass and inertia +20 % against the nominal Table 2 arm."""
    return ArmParameters().scaled(1, mass_scale=1.2, inertia_scale=1.2)


@dataclass(frozen=True)
class ScenarioConfig:
    """A whole scenario. ``T`` [s] sample period; ``duration`` [s] simulated time (default: two
    periods of eq. 69, 251.4 s). The Cartesian loop uses ``environment``, ``exosystem``, ``learner``,
    ``exploration``; the joint-space loop adds ``arm`` (the simulated, true arm), ``nominal_arm``
    (the controller's model), ``dob``, ``disturbance``, ``pd``, ``faults``.

    Divergence guards (``diagrams.run.simulate.DivergenceMonitor``): the run stops with
    ``SimulationDiverged`` when a plant's joint speed exceeds ``max_joint_speed`` [rad/s] (long before
    the error-controlled integrator would crawl on an exploding state) and, when ``max_wall_s`` [s]
    is given, when one simulation takes longer than that in wall time (no run can hang)."""

    T: float = 0.01
    duration: float = 251.4   # two periods of eq. (69) (2 x 125.66 s), rounded up
    environment: EnvironmentConfig = field(default_factory=EnvironmentConfig)
    exosystem: ExosystemConfig = field(default_factory=ExosystemConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)
    arm: ArmParameters = field(default_factory=_true_arm)
    nominal_arm: ArmParameters = field(default_factory=ArmParameters)
    dob: DobConfig = field(default_factory=DobConfig)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    pd: PdConfig = field(default_factory=PdConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)
    contact: ContactConfig = field(default_factory=ContactConfig)   # contact mode's learner (docs/contact.md)
    robot: RobotConfig = field(default_factory=RobotConfig)   # which arm (two_link: ``arm`` / ``nominal_arm``)
    hardware: HardwareConfig = field(default_factory=HardwareConfig)   # the LCM boundary (docs/hardware.md)
    integrator_accuracy: float = 1e-6
    reference_filter_hz: float | None = 2.0
    max_joint_speed: float = 100.0
    max_wall_s: float | None = None

    def __post_init__(self) -> None:
        for name, cls in _SECTIONS.items():
            if not isinstance(getattr(self, name), cls):
                raise TypeError(f"{name} must be a {cls.__name__}, got {type(getattr(self, name)).__name__}")
        for name in ("T", "duration", "integrator_accuracy", "max_joint_speed"):
            if np.ndim(getattr(self, name)) != 0:
                raise ValueError(f"{name} must be a scalar, got {getattr(self, name)!r}")
        require_positive("T", self.T)
        if self.reference_filter_hz is not None:
            require_positive("reference_filter_hz", self.reference_filter_hz)
            nyquist = 0.5 / float(self.T)
            if not float(self.reference_filter_hz) < nyquist:
                raise ValueError(f"reference_filter_hz must be below the Nyquist frequency 1/(2T) = {nyquist:g} Hz, "
                                 f"got {self.reference_filter_hz:g}")
        require_positive("duration", self.duration)
        self.contact.check_sample_period(self.T)
        if not float(self.duration) >= float(self.T):
            raise ValueError(f"duration must be >= T = {self.T:g} s (at least one sample), got {self.duration:g}")
        require_positive("integrator_accuracy", self.integrator_accuracy)
        require_positive("max_joint_speed", self.max_joint_speed)
        if self.max_wall_s is not None:
            require_positive("max_wall_s", self.max_wall_s)
        if self.exploration.kind == "sines" and abs(self.exploration.sample_period - self.T) > 1e-12 * self.T:
            raise ValueError(f"exploration.sample_period must equal T = {self.T:g} s for kind 'sines', "
                             f"got {self.exploration.sample_period:g}")
        x0 = np.asarray(self.environment.x0, float)
        if x0.ndim != 1 or x0.size < 1:
            raise ValueError(f"environment.x0 must be a vector with one entry per axis, got shape {x0.shape}")
        if self.learner.initial_gain is not None and len(self.learner.initial_gain) != 1 + self.exosystem.m:
            raise ValueError(f"learner.initial_gain must have 1 + m = {1 + self.exosystem.m} entries "
                             f"(x and the exosystem state), got {len(self.learner.initial_gain)}")
        if self.learner.fixed_gain is not None and len(self.learner.fixed_gain) != 1 + self.exosystem.m:
            raise ValueError(f"learner.fixed_gain must have 1 + m = {1 + self.exosystem.m} entries "
                             f"(x and the exosystem state), got {len(self.learner.fixed_gain)}")
        tau_max = np.asarray(self.dob.tau_max, float)
        if tau_max.ndim > 1 or (tau_max.ndim == 1 and tau_max.shape != (self.arm.n_joints,)):
            raise ValueError(f"dob.tau_max must be a scalar or have one entry per joint ({self.arm.n_joints}), "
                             f"got shape {tau_max.shape}")
        if self.dob.preset == "paper" and self.arm.n_joints != 2:
            raise ValueError(f"dob.preset 'paper' is a 2-joint design (Phi_hat 4 x 4), got an arm with "
                             f"{self.arm.n_joints} joints")
        n_axes = len(self.environment.x0)
        if self.exosystem.n_axes != n_axes:
            raise ValueError(f"exosystem.sigma0 must have one row per environment axis ({n_axes}), "
                             f"got {self.exosystem.n_axes}")
        n = self.arm.n_joints
        if self.nominal_arm.n_joints != n:
            raise ValueError(f"nominal_arm must have as many joints as arm ({n}), got {self.nominal_arm.n_joints}")
        if len(self.disturbance.offset) != n:
            raise ValueError(f"disturbance.offset must have one entry per joint ({n}), got {len(self.disturbance.offset)}")
        if len(self.pd.Kp) != n or len(self.pd.Kd) != n:
            raise ValueError(f"pd.Kp and pd.Kd must have one entry per joint ({n})")
        self._check_reachable()

    def _check_reachable(self) -> None:
        """The initial reference p_rest + x0 and the set point p_rest + Ud sigma0 must be inside the
        nominal arm's workspace (2-link annulus), or the joint reference cannot exist."""
        if self.nominal_arm.n_joints != 2 or len(self.environment.x0) != 2:
            return
        l1, l2 = self.nominal_arm.lengths
        inner, outer = abs(l1 - l2), l1 + l2
        p_rest = np.asarray(self.p_rest)
        set_point = np.array(self.exosystem.sigma0) @ np.array(self.exosystem.Ud[0])
        for name, offset in (("environment.x0 (initial reference)", np.asarray(self.environment.x0, float)),
                             ("exosystem set point Ud sigma0", set_point)):
            radius = float(np.linalg.norm(p_rest + offset))
            if not inner < radius < outer:
                raise ValueError(f"{name}: target p_rest + {np.round(offset, 6).tolist()} = "
                                 f"{np.round(p_rest + offset, 6).tolist()} m is at distance {radius:.4g} m from the "
                                 f"base, outside the reachable annulus ({inner:.4g}, {outer:.4g}) m of nominal_arm")

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.T))

    @property
    def p_rest(self) -> tuple[float, float]:
        """World position of the environment's rest point (default: the nominal tip at q(0))."""
        if self.environment.p_rest is not None:
            return tuple(float(v) for v in self.environment.p_rest)
        return tuple(float(v) for v in forward_kinematics(self.nominal_arm.q0, self.nominal_arm.lengths))


_SECTIONS = {"environment": EnvironmentConfig, "exosystem": ExosystemConfig, "learner": LearnerConfig,
             "exploration": ExplorationConfig, "arm": ArmParameters, "nominal_arm": ArmParameters, "dob": DobConfig,
             "disturbance": DisturbanceConfig, "pd": PdConfig, "faults": FaultConfig,
             "contact": ContactConfig, "robot": RobotConfig,
             "hardware": HardwareConfig}

CartesianConfig = ScenarioConfig  # the Cartesian loop reads a subset of the scenario


# ----------------------------------------------------------------------------------------------
# dict form (metrics.json); the way back is diagrams.config.loader.config_from_dict
# ----------------------------------------------------------------------------------------------
def _to_plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _to_plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (tuple, list)):
        return [_to_plain(v) for v in value]
    if isinstance(value, Profile):
        return value.describe()
    return value


def config_to_dict(config: Any) -> dict:
    """Every field of a (nested) config dataclass as plain JSON-serialisable values."""
    return _to_plain(config)
