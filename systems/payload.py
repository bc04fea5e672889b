"""A payload picked up mid-run: a point mass at a frame's origin of a (true) MultibodyPlant.

:func:`add_point_mass` changes the frame's body's spatial inertia in a running plant context (the
controllers are not told); :func:`point_mass_gravity` is the torque that holds that mass against gravity,
G_m(q) = -J_v(q)^T m g (J_v the frame origin's translational Jacobian, g the plant's gravity vector):
what a robot that knows its load (Franka Desk's end-effector load) adds to its gravity compensation.
"""
from __future__ import annotations

import numpy as np
from pydrake.multibody.tree import SpatialInertia

POINT_RADIUS_M = 1e-3   # the point mass as a tiny solid sphere (its own rotational inertia negligible)


def add_point_mass(plant, plant_context, frame_name: str, mass: float) -> None:
    """Add ``mass`` [kg] at the origin of ``frame_name`` to its body in ``plant_context``."""
    frame = plant.GetFrameByName(frame_name)
    body = frame.body()
    p_frame = frame.GetFixedPoseInBodyFrame().translation()
    inertia = body.CalcSpatialInertiaInBodyFrame(plant_context)
    inertia += SpatialInertia.SolidSphereWithMass(float(mass), POINT_RADIUS_M).Shift(-p_frame)   # about the body origin
    body.SetSpatialInertiaInBodyFrame(plant_context, inertia)


def point_mass_gravity(J_v: np.ndarray, mass: float, gravity: np.ndarray) -> np.ndarray:
    """(n,) [N m] the joint torque holding ``mass`` [kg] at a point of translational Jacobian ``J_v``
    (3, n) against ``gravity`` (3,) [m/s^2]: -J_v^T m g."""
    return -np.asarray(J_v, dtype=float).T @ (float(mass) * np.asarray(gravity, dtype=float))
