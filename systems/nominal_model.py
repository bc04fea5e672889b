"""The controller's known model (eqs. 41-45): ``Phi_hat``, ``Gamma_hat``, ``G_hat``.

``nominal_model_from_arm`` builds it from nominal arm parameters the way docs/theory.md §6 prescribes:

1. a nominal ``MultibodyPlant`` of the arm **with gravity removed**;
2. Drake ``Linearize`` at ``(q_design, v = 0)`` with the actuation input fixed at zero, giving the
   continuous ``A = [[0, I], [0, 0]]``, ``B = [[0], [M(q_design)^-1]]`` (Coriolis terms vanish at
   ``v = 0``);
3. zero-order hold at ``T``: ``expm([[A, B], [0, 0]] T) = [[Phi_hat, Gamma_hat], [0, I]]`` (eq. 43).

Why gravity is removed from the linearised plant: the controller applies ``tau = u + G_hat(q)``
(eq. 45, ``u = tau - G_hat``), i.e. the nominal gravity is cancelled by feed-forward and
``Phi_hat, Gamma_hat`` must describe the dynamics *from u*, which is ``M(q) qddot = u`` (+ the
lumped mismatch F). Keeping gravity in the plant would (a) count it twice (once in ``G_hat``, once in
the gravity stiffness ``-dG/dq`` that would appear in ``A``), and (b) make ``(q_design, 0, u = 0)``
no equilibrium, so Drake's ``Linearize`` (rightly) refuses it. ``G_hat(q)`` itself is computed from
the nominal plant with gravity: ``G_hat(q) = -CalcGravityGeneralizedForces`` (the torque that holds
the arm against gravity).

``paper_preset`` holds the simulation data of Section 6 as printed (they describe no arm, erratum
E10, and the printed gains are unstable on them, E9); it is kept so that the errata can be shown.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np

from systems.validation import require_finite, require_positive

__all__ = [
    "NominalModel",
    "PaperPreset",
    "nominal_model_from_arm",
    "nominal_model_from_robot",
    "plant_linearization",
    "continuous_linearization",
    "zero_order_hold",
    "paper_preset",
]


def _frozen(array) -> np.ndarray:
    out = np.array(array, dtype=float, copy=True)
    out.flags.writeable = False
    return out


def _matrix(name: str, value, shape: tuple[int, int]) -> np.ndarray:
    array = require_finite(name, value)
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got shape {array.shape}")
    return array


@functools.lru_cache(maxsize=16)
def _gravity_plant(params):
    """(plant, its scratch context per thread: ``systems.arm.PlantScratch``) of the nominal arm WITH
    gravity, for G_hat(q); cached per parameter set."""
    from systems.arm import PlantScratch, build_arm_plant

    plant = build_arm_plant(params)
    return plant, PlantScratch(plant)


@dataclass(frozen=True, eq=False)
class NominalModel:
    """Known part of the discrete arm model (eq. 44): ``q_bar(k+1) = Phi q_bar + Gamma u + F``.

    Attributes:
        Phi: (2n, 2n) ``Phi_hat``; state ``q_bar = [q; qdot]``.
        Gamma: (2n, n) ``Gamma_hat``.
        T: sample period [s] (> 0).
        q_design: (n,) configuration of the linearisation [rad] (tuple).
        params: nominal ``ArmParameters`` (``G_hat(q)`` from its plant) or ``None``.
        gravity_constant: (n,) constant ``G_hat`` [N m] used when ``params`` is None (paper preset);
            ``None`` with ``params`` None means ``G_hat = 0``.
        gravity: callable ``q -> G_hat(q)`` (n,) [N m] of any nominal plant (e.g.
            ``systems.robot.RobotModel.gravity_torque``), used when ``params`` is None.
        name: label.

    Arrays are read-only numpy arrays (the dataclass compares by identity).
    """

    Phi: np.ndarray
    Gamma: np.ndarray
    T: float
    q_design: tuple[float, ...]
    params: object | None = None
    gravity_constant: tuple[float, ...] | None = None
    name: str = "nominal"
    gravity: object | None = None

    def __post_init__(self) -> None:
        Gamma = require_finite("Gamma", self.Gamma)
        if Gamma.ndim != 2 or Gamma.shape[0] != 2 * Gamma.shape[1]:
            raise ValueError(f"Gamma must have shape (2n, n), got shape {Gamma.shape}")
        n = Gamma.shape[1]
        Phi = _matrix("Phi", self.Phi, (2 * n, 2 * n))
        T = float(require_positive("T", self.T)) if np.ndim(self.T) == 0 else None
        if T is None:
            raise ValueError(f"T must be a positive scalar (s), got {self.T!r}")
        q_design = require_finite("q_design", self.q_design)
        if q_design.shape != (n,):
            raise ValueError(f"q_design must have shape ({n},), got shape {q_design.shape}")
        if self.params is not None:
            from systems.arm import ArmParameters

            if not isinstance(self.params, ArmParameters):
                raise TypeError(f"params must be an ArmParameters or None, got {type(self.params).__name__}")
            if self.params.n_joints != n:
                raise ValueError(f"params must describe {n} joints (Gamma has {n} columns), got {self.params.n_joints}")
        gravity_constant = None
        if self.gravity_constant is not None:
            g = require_finite("gravity_constant", self.gravity_constant)
            if g.shape != (n,):
                raise ValueError(f"gravity_constant must have shape ({n},), got shape {g.shape}")
            if self.params is not None:
                raise ValueError("gravity_constant must be None when params is given (G_hat comes from the plant)")
            gravity_constant = tuple(float(v) for v in g)
        if self.gravity is not None and (self.params is not None or gravity_constant is not None
                                         or not callable(self.gravity)):
            raise ValueError("gravity must be a callable q -> G_hat(q), given without params and gravity_constant")
        if not isinstance(self.name, str):
            raise TypeError(f"name must be a str, got {type(self.name).__name__}")
        object.__setattr__(self, "Phi", _frozen(Phi))
        object.__setattr__(self, "Gamma", _frozen(Gamma))
        object.__setattr__(self, "T", T)
        object.__setattr__(self, "q_design", tuple(float(v) for v in q_design))
        object.__setattr__(self, "gravity_constant", gravity_constant)

    @property
    def n_joints(self) -> int:
        return self.Gamma.shape[1]

    def gravity_torque(self, q) -> np.ndarray:
        """``G_hat(q)`` (n,) [N m]: the nominal torque that balances gravity at ``q`` (eq. 44, 45).

        From the nominal plant: ``-CalcGravityGeneralizedForces`` (Spong's ``G(q) = dV/dq``); the
        paper preset returns its constant ``G_hat``.
        """
        n = self.n_joints
        q = np.asarray(q, dtype=float)
        if q.shape != (n,):
            raise ValueError(f"q must have shape ({n},), got shape {q.shape}")
        if self.gravity is not None:
            return np.asarray(self.gravity(q), dtype=float)
        if self.params is None:
            return np.zeros(n) if self.gravity_constant is None else np.array(self.gravity_constant)
        plant, scratch = _gravity_plant(self.params)
        context = scratch.context()
        plant.SetPositions(context, q)
        return -np.asarray(plant.CalcGravityGeneralizedForces(context), dtype=float)


def zero_order_hold(A, B, T: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation (eq. 43): ``expm([[A, B], [0, 0]] T) = [[Phi, Gamma], [0, I]]``."""
    from scipy.linalg import expm

    A = require_finite("A", A)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"A must be square, got shape {A.shape}")
    N = A.shape[0]
    B = require_finite("B", B)
    if B.ndim != 2 or B.shape[0] != N:
        raise ValueError(f"B must have shape ({N}, m), got shape {B.shape}")
    T = float(require_positive("T", T))
    m = B.shape[1]
    augmented = np.zeros((N + m, N + m))
    augmented[:N, :N] = A
    augmented[:N, N:] = B
    E = expm(augmented * T)
    return E[:N, :N].copy(), E[:N, N:].copy()


def continuous_linearization(params, q_design) -> tuple[np.ndarray, np.ndarray]:
    """Drake ``Linearize`` of the nominal arm plant with gravity removed at ``(q_design, v = 0)``.

    The actuation input (the linearisation input) is fixed at zero, the applied generalized force
    input at zero. Returns the continuous ``(A, B)`` with state ``[q; v]``.
    """
    from systems.arm import ArmParameters, build_arm_plant

    if not isinstance(params, ArmParameters):
        raise TypeError(f"params must be an ArmParameters, got {type(params).__name__}")
    n = params.n_joints
    q_design = require_finite("q_design", q_design)
    if q_design.shape != (n,):
        raise ValueError(f"q_design must have shape ({n},), got shape {q_design.shape}")
    gravity_free = dataclasses.replace(params, gravity=(0.0, 0.0, 0.0))
    return plant_linearization(build_arm_plant(gravity_free), q_design)


def plant_linearization(plant, q_design) -> tuple[np.ndarray, np.ndarray]:
    """Drake ``Linearize`` of a finalized, continuous, gravity-free ``plant`` at ``(q_design, v = 0)``
    from its actuation input (applied generalized force fixed at zero): ``(A, B)``, state ``[q; v]``."""
    from pydrake.systems.framework import OutputPortSelection
    from pydrake.systems.primitives import Linearize

    q_design = require_finite("q_design", q_design)
    if q_design.shape != (plant.num_positions(),):
        raise ValueError(f"q_design must have shape ({plant.num_positions()},), got shape {q_design.shape}")
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q_design)
    plant.SetVelocities(context, np.zeros(plant.num_velocities()))
    actuation = plant.get_actuation_input_port()
    actuation.FixValue(context, np.zeros(plant.num_actuated_dofs()))
    plant.get_applied_generalized_force_input_port().FixValue(context, np.zeros(plant.num_velocities()))
    linear = Linearize(
        plant,
        context,
        input_port_index=actuation.get_index(),
        output_port_index=OutputPortSelection.kNoOutput,
    )
    return np.asarray(linear.A(), dtype=float), np.asarray(linear.B(), dtype=float)


def nominal_model_from_robot(robot, T: float, q_design=None) -> NominalModel:
    """Nominal model of any loaded robot (``systems.robot.RobotModel``, n joints, 2n states):
    ``Linearize`` of its gravity-free nominal plant at ``(q_design, 0)`` + ZOH at ``T`` (eq. 43);
    ``G_hat(q)`` from its nominal plant with gravity. ``q_design`` defaults to ``robot.q0``."""
    T = float(require_positive("T", T))
    q_design = np.asarray(robot.q0 if q_design is None else q_design, dtype=float)
    A, B = plant_linearization(robot.nominal_gravity_free, q_design)
    Phi, Gamma = zero_order_hold(A, B, T)
    return NominalModel(Phi=Phi, Gamma=Gamma, T=T, q_design=tuple(q_design), gravity=robot.gravity_torque,
                        name=f"{robot.config.preset} ({robot.n} joints) ZOH at q0, T = {T:g} s")


def nominal_model_from_arm(params, T: float, q_design=None) -> NominalModel:
    """Nominal model of the arm: Drake linearisation (gravity removed) + ZOH at ``T`` (eq. 43).

    Args:
        params: nominal ``ArmParameters`` (what the controller believes; the simulated plant may differ).
        T: sample period [s] (> 0).
        q_design: design configuration [rad], default ``params.q0``.
    """
    from systems.arm import ArmParameters

    if not isinstance(params, ArmParameters):
        raise TypeError(f"params must be an ArmParameters, got {type(params).__name__}")
    if np.ndim(T) != 0:
        raise ValueError(f"T must be a positive scalar (s), got {T!r}")
    T = float(require_positive("T", T))
    q_design = np.asarray(params.q0 if q_design is None else q_design, dtype=float)
    A, B = continuous_linearization(params, q_design)
    Phi, Gamma = zero_order_hold(A, B, T)
    label = ", ".join(f"{v:.4g}" for v in q_design)
    return NominalModel(Phi=Phi, Gamma=Gamma, T=T, q_design=tuple(q_design), params=params,
                        name=f"arm ZOH at q = ({label}), T = {T:g} s")


# ----------------------------------------------------------------------------------------------
# the paper's simulation data (Section 6), as printed
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PaperPreset:
    """Section 6 data of the paper, as printed (arrays read-only).

    Reading of the printed blocks (documented choice): the gains act on ``xi_e = [q error; qdot
    error]`` and ``F_hat`` (both 2n = 4), so each n x 2n gain is its two printed 2 x 2 blocks side by
    side: ``K1 = [K11 K12]`` (K11 the position gains -50/-20, K12 the velocity gains),
    ``K2 = [K21 K22]`` with ``K21 = K22 = 0.1 [[0.15, 0.25], [0.35, 0.5]]``, ``V1 = [V11 V12]``;
    ``K3 = [K31 K32]`` (4 x 2 blocks side by side: 2n x 2n as eq. 56 requires with Uf = I4); ``V2``
    is printed whole (2 x 4).
    """

    Phi: np.ndarray        # Phi_hat = 0.1 I4
    Gamma: np.ndarray      # Gamma_hat = [I2; I2]
    G_hat: np.ndarray      # [0.001, 0.001]
    Wf: np.ndarray
    Uf: np.ndarray
    K1: np.ndarray
    K2: np.ndarray
    K3: np.ndarray
    V1: np.ndarray
    V2: np.ndarray
    T: float = 0.01
    q0: tuple[float, ...] = (math.pi / 3, 2 * math.pi / 3)

    @property
    def model(self) -> NominalModel:
        return NominalModel(Phi=self.Phi, Gamma=self.Gamma, T=self.T, q_design=self.q0,
                            gravity_constant=tuple(self.G_hat), name="paper preset (Section 6)")


def paper_preset() -> PaperPreset:
    """The paper's simulation data (Section 6) exactly as printed; see :class:`PaperPreset`."""
    K11 = np.array([[-50.0, -6.0], [-5.0, -20.0]])
    K12 = np.array([[-5.5, -0.5], [-2.0, -1.0]])
    K21 = 0.1 * np.array([[0.15, 0.25], [0.35, 0.5]])
    K22 = 0.1 * np.array([[0.15, 0.25], [0.35, 0.5]])
    K31 = np.array([[0.1, 0.2], [-0.1, 0.2], [0.1, -0.1], [-0.001, 0.1]])
    K32 = np.array([[0.3, 0.4], [0.1, 0.3], [0.6, 0.4], [-0.001, 0.1]])
    V11 = np.array([[-0.4967, 0.0014], [0.0037, -0.5073]])
    V12 = np.array([[-0.4981, -0.0082], [0.0037, -0.4898]])
    V2 = np.array([[0.5, 0.0, 0.5, 0.0], [0.5, 0.5, 0.5, 0.0]])
    Wf = np.array([[1.0, 0.1, -0.1, 1.0], [-0.2, 1.0, 0.3, 1.0], [0.0, -1.0, 0.1, 3.0], [0.2, 0.0, -1.0, 0.1]])
    preset = PaperPreset(
        Phi=_frozen(0.1 * np.eye(4)),
        Gamma=_frozen(np.vstack([np.eye(2), np.eye(2)])),
        G_hat=_frozen([0.001, 0.001]),
        Wf=_frozen(Wf),
        Uf=_frozen(np.eye(4)),
        K1=_frozen(np.hstack([K11, K12])),
        K2=_frozen(np.hstack([K21, K22])),
        K3=_frozen(np.hstack([K31, K32])),
        V1=_frozen(np.hstack([V11, V12])),
        V2=_frozen(V2),
    )
    shapes = {"Phi": (4, 4), "Gamma": (4, 2), "G_hat": (2,), "Wf": (4, 4), "Uf": (4, 4), "K1": (2, 4),
              "K2": (2, 4), "K3": (4, 4), "V1": (2, 4), "V2": (2, 4)}
    for name, shape in shapes.items():
        if getattr(preset, name).shape != shape:  # pragma: no cover - guards the transcription
            raise ValueError(f"paper preset {name} must have shape {shape}, got {getattr(preset, name).shape}")
    return preset
