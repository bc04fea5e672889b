"""Planar serial arm (Table 2 of Yang et al. 2017) as a Drake MultibodyPlant, plus closed-form kinematics.

The arm moves in the world x-y plane; every joint turns about z; joint angles are relative (Spong):
link ``i`` points along ``theta_i = q_1 + ... + q_i`` and the tip is at

    p = [sum_i l_i cos(theta_i), sum_i l_i sin(theta_i)]          (eq. 3, x = psi(q))

Any number of links is supported; the closed-form inverse kinematics (eq. 3, q_r = phi(x_r)) is for
two links. The closed-form functions are plain Python math (they run every control step); the
``PlantKinematics`` class computes the same quantities through the MultibodyPlant for cross-checks
and for arms where the closed form does not apply.

Units: SI (kg, m, s, rad, N m). Shapes: ``q`` is ``(n,)``, positions are ``(2,)``, Jacobians ``(2, n)``.
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from systems.validation import as_float_array, require_finite

__all__ = [
    "ArmParameters",
    "UnreachableError",
    "PlantKinematics",
    "PlantScratch",
    "add_arm",
    "build_arm_plant",
    "add_arm_to_builder",
    "tip_frame",
    "forward_kinematics",
    "tip_jacobian",
    "tip_jacobian_rows",
    "inverse_kinematics_2link",
    "TIP_FRAME_NAME",
]

TIP_FRAME_NAME = "tip"

# Rotational inertia of a link about its own x axis (along the link), as a fraction of the z inertia.
# A slender rod has (almost) none about its axis; the y inertia equals the z one. Both are irrelevant
# for planar motion about z; they only make the spatial inertia physically valid (triangle inequality).
_AXIAL_INERTIA_FRACTION = 1e-3


def _float_tuple(name: str, value: object) -> tuple[float, ...]:
    array = as_float_array(name, value)
    if array.ndim != 1:
        raise ValueError(f"{name} must be a 1-D sequence of numbers, got shape {array.shape}")
    return tuple(float(v) for v in array)


@dataclass(frozen=True)
class ArmParameters:
    """Physical parameters of a planar n-link serial arm (defaults: Table 2 of the paper).

    Attributes:
        masses: link masses [kg], one per link, each > 0.
        lengths: link lengths [m] (joint i -> joint i+1, the last one to the tip), each > 0.
        com_distances: distance [m] from joint i to the centre of mass of link i along the link,
            in [0, lengths[i]].
        inertias: rotational inertia [kg m^2] of link i about z at its centre of mass, each > 0.
        gravity: gravity vector [m/s^2] in the world frame, length 3 (default in-plane, -y).
        q0: initial joint angles [rad], relative (Spong), length n.
    """

    masses: tuple[float, ...] = (1.0, 1.0)
    lengths: tuple[float, ...] = (0.2, 0.2)
    com_distances: tuple[float, ...] = (0.1, 0.1)
    inertias: tuple[float, ...] = (0.003, 0.003)
    gravity: tuple[float, float, float] = (0.0, -9.81, 0.0)
    q0: tuple[float, ...] = (math.pi / 3, 2 * math.pi / 3)

    def __post_init__(self) -> None:
        fields = ("masses", "lengths", "com_distances", "inertias", "gravity", "q0")
        for name in fields:
            object.__setattr__(self, name, _float_tuple(name, getattr(self, name)))
        n = len(self.masses)
        if n < 1:
            raise ValueError(f"masses must have at least one entry (one per link), got {self.masses}")
        for name in ("lengths", "com_distances", "inertias", "q0"):
            value = getattr(self, name)
            if len(value) != n:
                raise ValueError(
                    f"{name} must have one entry per link ({n}, the length of masses), "
                    f"got {len(value)} entries: {value}"
                )
        for name in ("masses", "lengths", "inertias"):
            value = getattr(self, name)
            for i, v in enumerate(value):
                if not (math.isfinite(v) and v > 0):
                    raise ValueError(f"{name}[{i}] must be finite and > 0, got {v} ({name} = {value})")
        for i, (c, length) in enumerate(zip(self.com_distances, self.lengths)):
            if not (math.isfinite(c) and 0.0 <= c <= length):
                raise ValueError(
                    f"com_distances[{i}] must be in [0, lengths[{i}]] = [0, {length}], got {c}"
                )
        if len(self.gravity) != 3:
            raise ValueError(f"gravity must have 3 entries (world x, y, z), got {len(self.gravity)}: {self.gravity}")
        require_finite("gravity", self.gravity)
        require_finite("q0", self.q0)

    @property
    def n_joints(self) -> int:
        """Number of links = joints = actuators."""
        return len(self.masses)

    def scaled(self, link: int, mass_scale: float = 1.0, inertia_scale: float = 1.0) -> "ArmParameters":
        """Copy with the mass and inertia of one link scaled.

        Args:
            link: 0-based link index (``scaled(1, 1.2, 1.2)`` is the paper's "link 2, 20 % heavier").
            mass_scale, inertia_scale: factors (> 0) applied to ``masses[link]`` and ``inertias[link]``.
        """
        if isinstance(link, bool) or not isinstance(link, (int, np.integer)) or not 0 <= int(link) < self.n_joints:
            raise ValueError(f"link must be an integer in [0, {self.n_joints - 1}] (0-based), got {link!r}")
        for name, s in (("mass_scale", mass_scale), ("inertia_scale", inertia_scale)):
            if not (math.isfinite(float(s)) and float(s) > 0):
                raise ValueError(f"{name} must be finite and > 0, got {s}")
        masses = list(self.masses)
        inertias = list(self.inertias)
        masses[int(link)] *= float(mass_scale)
        inertias[int(link)] *= float(inertia_scale)
        return replace(self, masses=tuple(masses), inertias=tuple(inertias))

    def horizontal(self) -> "ArmParameters":
        """Copy with gravity along -z (perpendicular to the plane of motion): G(q) = 0."""
        return replace(self, gravity=(0.0, 0.0, -9.81))


# --------------------------------------------------------------------------------------------------
# Drake model
# --------------------------------------------------------------------------------------------------


def _link_spatial_inertia(mass: float, com_distance: float, inertia_z: float):
    from pydrake.multibody.tree import RotationalInertia, SpatialInertia

    inertia_x = _AXIAL_INERTIA_FRACTION * inertia_z
    central = RotationalInertia(inertia_x, inertia_z, inertia_z)
    return SpatialInertia.MakeFromCentralInertia(mass, np.array([com_distance, 0.0, 0.0]), central)


def add_arm(plant, params: ArmParameters, name: str = "arm"):
    """Add the arm to ``plant`` (not finalized) and set the plant's gravity from ``params``.

    Creates, in a new model instance ``name``: bodies ``link1..linkn`` (body frame at the joint,
    the link along +x, COM at ``com_distances[i]`` on +x), revolute joints ``joint1..jointn`` about z
    (joint 1 at the world origin, joint i+1 at ``lengths[i]`` along link i's x axis), actuators
    ``actuator1..actuatorn`` (no effort limit) and a frame ``"tip"`` at ``lengths[-1]`` along the
    last link.

    Returns:
        The ModelInstanceIndex of the arm.
    """
    from pydrake.math import RigidTransform
    from pydrake.multibody.tree import FixedOffsetFrame, RevoluteJoint

    if not isinstance(params, ArmParameters):
        raise TypeError(f"params must be an ArmParameters, got {type(params).__name__}")
    instance = plant.AddModelInstance(name)
    z_axis = np.array([0.0, 0.0, 1.0])
    parent_frame = plant.world_frame()
    for i in range(params.n_joints):
        body = plant.AddRigidBody(
            f"link{i + 1}",
            instance,
            _link_spatial_inertia(params.masses[i], params.com_distances[i], params.inertias[i]),
        )
        joint = plant.AddJoint(RevoluteJoint(f"joint{i + 1}", parent_frame, body.body_frame(), z_axis))
        plant.AddJointActuator(f"actuator{i + 1}", joint, math.inf)
        end_frame_name = TIP_FRAME_NAME if i == params.n_joints - 1 else f"link{i + 1}_end"
        parent_frame = plant.AddFrame(
            FixedOffsetFrame(end_frame_name, body.body_frame(), RigidTransform([params.lengths[i], 0.0, 0.0]))
        )
    plant.mutable_gravity_field().set_gravity_vector(np.asarray(params.gravity, dtype=float))
    return instance


def build_arm_plant(params: ArmParameters | None = None, time_step: float = 0.0):
    """A standalone finalized MultibodyPlant of the arm (continuous if ``time_step == 0``)."""
    from pydrake.multibody.plant import MultibodyPlant

    params = ArmParameters() if params is None else params
    plant = MultibodyPlant(time_step=_checked_time_step(time_step))
    add_arm(plant, params)
    plant.Finalize()
    return plant


def add_arm_to_builder(builder, params: ArmParameters | None = None, time_step: float = 0.0):
    """Add plant + SceneGraph to ``builder`` with the arm and simple visual geometry; finalized.

    Each link gets a box along its length, each joint a cylinder about z, the tip a sphere.

    Returns:
        ``(plant, scene_graph)``.
    """
    from pydrake.geometry import Box, Cylinder, Sphere
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph

    params = ArmParameters() if params is None else params
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, _checked_time_step(time_step))
    instance = add_arm(plant, params)
    link_color = np.array([0.2, 0.4, 0.8, 1.0])
    joint_color = np.array([0.3, 0.3, 0.3, 1.0])
    tip_color = np.array([0.9, 0.2, 0.2, 1.0])
    scale = max(params.lengths)
    width = 0.1 * scale
    for i in range(params.n_joints):
        body = plant.GetBodyByName(f"link{i + 1}", instance)
        length = params.lengths[i]
        plant.RegisterVisualGeometry(
            body, RigidTransform([0.5 * length, 0.0, 0.0]), Box(length, 0.5 * width, 0.5 * width),
            f"link{i + 1}_visual", link_color,
        )
        plant.RegisterVisualGeometry(
            body, RigidTransform(), Cylinder(0.5 * width, 0.8 * width), f"joint{i + 1}_visual", joint_color
        )
    last = plant.GetBodyByName(f"link{params.n_joints}", instance)
    plant.RegisterVisualGeometry(
        last, RigidTransform([params.lengths[-1], 0.0, 0.0]), Sphere(0.4 * width), "tip_visual", tip_color
    )
    plant.Finalize()
    return plant, scene_graph


class PlantScratch:
    """A scratch ``Context`` of ``plant`` (any ``System``: a plant, or a wrapped diagram) per thread,
    for pure functions of q (or of a state) evaluated inside a block's callbacks (set the positions,
    evaluate, read back): one context per thread (``threading.local``), so two threads never
    interleave their set/evaluate pairs; within a thread the pair runs without a callback in
    between, so simulation contexts cannot interfere."""

    def __init__(self, plant) -> None:
        self.plant = plant
        self._local = threading.local()

    def context(self):
        """This thread's scratch context (created on first use)."""
        context = getattr(self._local, "context", None)
        if context is None:
            context = self._local.context = self.plant.CreateDefaultContext()
        return context


def tip_frame(plant, model_instance=None):
    """The ``"tip"`` frame of the arm (of ``model_instance`` if the plant holds several arms)."""
    if model_instance is None:
        return plant.GetFrameByName(TIP_FRAME_NAME)
    return plant.GetFrameByName(TIP_FRAME_NAME, model_instance)


def _checked_time_step(time_step: float) -> float:
    value = float(time_step)
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"time_step must be finite and >= 0 (0 = continuous plant), got {time_step}")
    return value


class PlantKinematics:
    """Tip position and translational Jacobian (world x-y) computed by a MultibodyPlant.

    Pure functions of q, evaluated in this thread's scratch context of ``plant`` (finalized, double;
    :class:`PlantScratch`). For revolute joints v = qdot, so the Jacobian with respect to v is
    d p_tip / d q. With ``model_instance`` (a plant holding several arms), ``q`` and the Jacobian
    columns are that arm's; the other arms stay at their defaults.
    """

    def __init__(self, plant, model_instance=None) -> None:
        from pydrake.multibody.tree import JacobianWrtVariable

        self._plant = plant
        self._scratch = PlantScratch(plant)
        self._tip = tip_frame(plant, model_instance)
        self._world = plant.world_frame()
        self._wrt = JacobianWrtVariable.kV
        self._instance = model_instance
        self.n = plant.num_positions() if model_instance is None else plant.num_positions(model_instance)
        self._origin = np.zeros(3)

    def _set(self, q):
        """This thread's scratch context at ``q`` (read it before any other call in the thread)."""
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape != (self.n,):
            raise ValueError(f"q must have shape ({self.n},), got shape {q.shape}")
        context = self._scratch.context()
        if self._instance is None:
            self._plant.SetPositions(context, q)
        else:
            self._plant.SetPositions(context, self._instance, q)
        return context

    def position(self, q) -> np.ndarray:
        """Tip position [m], shape (2,), world x-y."""
        p = self._plant.CalcPointsPositions(self._set(q), self._tip, self._origin, self._world)
        return np.array(p[:2, 0])

    def jacobian(self, q) -> np.ndarray:
        """d p_tip / d q [m/rad], shape (2, n)."""
        J = self._plant.CalcJacobianTranslationalVelocity(
            self._set(q), self._wrt, self._tip, self._origin, self._world, self._world
        )
        if self._instance is None:
            return np.array(J[:2, :])
        return np.vstack([self._plant.GetVelocitiesFromArray(self._instance, J[row]) for row in range(2)])


# --------------------------------------------------------------------------------------------------
# Closed-form planar kinematics (eq. 3)
# --------------------------------------------------------------------------------------------------


def forward_kinematics(q: Sequence[float], lengths: Sequence[float]) -> np.ndarray:
    """Tip position x = psi(q) [m], shape (2,), for relative joint angles q [rad] (any n)."""
    if len(q) != len(lengths):
        raise ValueError(f"q must have one angle per link ({len(lengths)}), got {len(q)}")
    theta = 0.0
    x = 0.0
    y = 0.0
    for qi, li in zip(q, lengths):
        theta += float(qi)
        x += li * math.cos(theta)
        y += li * math.sin(theta)
    return np.array([x, y])


def tip_jacobian_rows(q: Sequence[float], lengths: Sequence[float]) -> tuple[list[float], list[float]]:
    """Rows (dx/dq, dy/dq) of the tip Jacobian J(q) [m/rad] as plain-float lists of length n.

    The one implementation of J(q) (eq. 3 differentiated): link i points along theta_i = q_1 + ... + q_i,
    joint i moves links i..n-1, so ``J[0, i] = -sum_{j>=i} l_j sin(theta_j)``, ``J[1, i] = sum_{j>=i}
    l_j cos(theta_j)``. Plain floats because the interaction-torque and contact blocks call it at every
    integrator stage; :func:`tip_jacobian` is the array form.
    """
    n = len(lengths)
    if len(q) != n:
        raise ValueError(f"q must have one angle per link ({n}), got {len(q)}")
    dx = [0.0] * n
    dy = [0.0] * n
    theta = 0.0
    for i in range(n):
        theta += float(q[i])
        dx[i] = lengths[i] * math.cos(theta)
        dy[i] = lengths[i] * math.sin(theta)
    row_x = [0.0] * n
    row_y = [0.0] * n
    sx = 0.0
    sy = 0.0
    for i in range(n - 1, -1, -1):  # joint i moves links i..n-1
        sx += dx[i]
        sy += dy[i]
        row_x[i] = -sy
        row_y[i] = sx
    return row_x, row_y


def tip_jacobian(q: Sequence[float], lengths: Sequence[float]) -> np.ndarray:
    """J(q) = d p_tip / d q [m/rad], shape (2, n); tau_e = J^T f_e (rows of :func:`tip_jacobian_rows`)."""
    return np.array(tip_jacobian_rows(q, lengths))


class UnreachableError(ValueError):
    """The Cartesian target lies outside the arm's reachable annulus."""


def inverse_kinematics_2link(
    p: Sequence[float], lengths: Sequence[float], elbow_sign: float, q1_near: float | None = None
) -> np.ndarray:
    """Closed-form 2-link IK q_r = phi(x_r) [rad], shape (2,).

    Args:
        p: target tip position [m], shape (2,).
        lengths: (l1, l2) [m].
        elbow_sign: sign of q2 on the branch to keep (q0 = (pi/3, 2pi/3) has q2 > 0 -> +1); nonzero.
        q1_near: if given, q1 is shifted by a multiple of 2 pi to be nearest to it (arctan2 jumps at
            +-pi, so pass the previous q1 to get a continuous path); otherwise q1 is in (-pi, pi].

    Raises:
        UnreachableError: ``|p|`` outside ``[|l1 - l2|, l1 + l2]``.
    """
    if len(lengths) != 2:
        raise ValueError(f"lengths must have 2 entries for the 2-link IK, got {len(lengths)}")
    if len(p) != 2:
        raise ValueError(f"p must have 2 entries (x, y), got {len(p)}")
    l1 = float(lengths[0])
    l2 = float(lengths[1])
    x = float(p[0])
    y = float(p[1])
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"p must be finite, got ({x}, {y})")
    if not (elbow_sign != 0 and math.isfinite(elbow_sign)):
        raise ValueError(f"elbow_sign must be a finite nonzero number (sign of q2), got {elbow_sign}")
    r = math.hypot(x, y)
    r_min = abs(l1 - l2)
    r_max = l1 + l2
    tolerance = 1e-12 * r_max  # round-off only: a target exactly on the boundary is reachable
    if r > r_max + tolerance or r < r_min - tolerance:
        raise UnreachableError(
            f"p = ({x:.6g}, {y:.6g}) is unreachable: its distance from the base is {r:.6g} m, "
            f"the reachable annulus is [|l1 - l2|, l1 + l2] = [{r_min:.6g}, {r_max:.6g}] m"
        )
    cos_q2 = (r * r - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    cos_q2 = min(1.0, max(-1.0, cos_q2))  # round-off at the boundary of the annulus
    q2 = math.copysign(math.acos(cos_q2), elbow_sign)
    q1 = math.atan2(y, x) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
    if q1_near is not None:
        q1 += 2.0 * math.pi * round((float(q1_near) - q1) / (2.0 * math.pi))
    else:
        q1 = math.atan2(math.sin(q1), math.cos(q1))
    return np.array([q1, q2])
