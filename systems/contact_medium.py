"""A compliant medium at a frame of any MultibodyPlant: one Kelvin-Voigt element per learned world axis.

Per learned axis i (a subset of world x, y, z; ``contact.axes``) the frame origin P is held by a
spring-damper at the rest point p_rest::

    x_i = (p_P(q) - p_rest)_i,   xdot_i = (J_P(q) v)_i,   f_i = -(Ce_i(k) xdot_i + Ke_i(k) x_i)

(eq. 69's time-varying damping per sample k = floor(t / T) from a :class:`systems.environment.Profile`),
and the plant receives ``J_P(q)^T f`` (f in world, zero on the axes that are not learned) on its
applied generalised-force input, evaluated from the plant's own state at every integrator stage.
The 2-link arm's closed-form version is :class:`systems.contact_environment.ContactEnvironment`;
this block works on any plant (the Panda's ``panda_hand_tcp`` by default in
``diagrams.wiring.robot_contact``).

Ports (n_a learned axes, n_v velocities): input ``state`` [q; v]; outputs ``generalized_force``
(n_v) [N m], ``force`` (3) [N] (world, zeros off the learned axes), ``axis_force`` (n_a) [N],
``penetration`` (n_a) [m], ``velocity`` (n_a) [m/s], ``parameters`` [Ce..., Ke...] (2 n_a).
"""
from __future__ import annotations

import functools

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import BasicVector, Context, LeafSystem, ValueProducer

from systems.arm import PlantScratch
from systems.contact_environment import kelvin_voigt_force
from systems.contact_learning import AXIS_NAMES, check_axes
from systems.environment import Profile, SinusoidProfile, sample_index
from systems.validation import require_positive, require_shape


def axis_indices(axes) -> np.ndarray:
    """World indices (0, 1, 2) of the axis names ``axes`` (checked: ``contact.axes``)."""
    return np.array([AXIS_NAMES.index(a) for a in check_axes(axes)], dtype=int)


def frame_by_name(plant, frame_name: str):
    """The plant's frame ``frame_name``; ValueError naming ``contact.frame`` when the model has none."""
    if not (isinstance(frame_name, str) and plant.HasFrameNamed(frame_name)):
        raise ValueError(f"contact.frame: no frame {frame_name!r} in the robot model")
    return plant.GetFrameByName(frame_name)


class FrameKinematics:
    """World position and translational Jacobian of a frame origin of ``plant``: a pure function of
    q, evaluated in this thread's scratch context of the plant (:class:`systems.arm.PlantScratch`:
    set q, then read, with no callback in between; nothing of a call stays on ``self``)."""

    def __init__(self, plant, frame_name: str):
        self.plant = plant
        self.frame = frame_by_name(plant, frame_name)
        self._scratch = PlantScratch(plant)
        self.nq, self.nv = plant.num_positions(), plant.num_velocities()
        self._origin = np.zeros(3)

    def evaluate(self, state) -> tuple[np.ndarray, np.ndarray]:
        """(p (3,) [m], J (3, n_v)) at the plant state [q; v]."""
        plant, context = self.plant, self._scratch.context()
        plant.SetPositions(context, np.asarray(state[:self.nq], dtype=float))
        world = plant.world_frame()
        p = self.frame.CalcPoseInWorld(context).translation()
        J = plant.CalcJacobianTranslationalVelocity(context, JacobianWrtVariable.kV, self.frame, self._origin,
                                                    world, world)
        return np.asarray(p, dtype=float), np.asarray(J, dtype=float)


class ContactMedium(LeafSystem):
    """Kelvin-Voigt medium on the learned world axes at a frame of ``plant`` (module docstring).

    Args:
        plant: finalized MultibodyPlant whose state drives the block (its kinematics are used).
        frame_name: the contact frame (e.g. ``panda_hand_tcp``).
        p_rest: (3,) world rest point [m] (x = 0).
        profile: Ce(k), Ke(k) per learned axis (default eq. 69 at the paper's scale).
        T: sample period of the profile [s].
        axes: learned world axes, a subset of ("x", "y", "z").
    """

    def __init__(self, plant, frame_name: str, p_rest, profile: Profile | None = None, T: float = 0.01,
                 axes=AXIS_NAMES):
        super().__init__()
        self.profile = profile if profile is not None else SinusoidProfile()
        if not isinstance(self.profile, Profile):
            raise TypeError(f"profile must be a systems.environment.Profile, got {type(self.profile).__name__}")
        self.T = float(require_positive("T", T))
        self.p_rest = require_shape("p_rest", p_rest, (3,)).astype(float).copy()
        self.axes = check_axes(axes)
        self.index = axis_indices(self.axes)
        self.n_axes = n_a = len(self.index)
        self.kinematics = FrameKinematics(plant, frame_name)
        nq, nv = self.kinematics.nq, self.kinematics.nv
        self._state = self.DeclareVectorInputPort("state", nq + nv)
        tickets = {self._state.ticket(), self.time_ticket()}
        # (Ce, Ke) of a sample k: a bounded memo of the pure function :meth:`parameters` (read at every
        # integrator stage; functools.lru_cache is thread-safe, the arrays read-only); the contact
        # (x, xdot, f, J^T f): a Drake cache entry (per context), once per (time, state) for every output
        self._sample_parameters = functools.lru_cache(maxsize=16)(self._read_only_parameters)
        self._contact_entry = self.DeclareCacheEntry(
            "contact", ValueProducer(allocate=lambda: AbstractValue.Make(()), calc=self._calc_contact),
            prerequisites_of_calc=tickets)
        self.DeclareVectorOutputPort("generalized_force", nv, lambda c, o: o.SetFromVector(self._contact(c)[3]),
                                     prerequisites_of_calc=tickets)
        self.DeclareVectorOutputPort("force", 3, lambda c, o: o.SetFromVector(self._contact(c)[2]),
                                     prerequisites_of_calc=tickets)
        self.DeclareVectorOutputPort("axis_force", n_a,
                                     lambda c, o: o.SetFromVector(self._contact(c)[2][self.index]),
                                     prerequisites_of_calc=tickets)
        self.DeclareVectorOutputPort("penetration", n_a, lambda c, o: o.SetFromVector(self._contact(c)[0]),
                                     prerequisites_of_calc=tickets)
        self.DeclareVectorOutputPort("velocity", n_a, lambda c, o: o.SetFromVector(self._contact(c)[1]),
                                     prerequisites_of_calc=tickets)
        self.DeclareVectorOutputPort("parameters", 2 * n_a, self._calc_parameters,
                                     prerequisites_of_calc={self.time_ticket()})

    def parameters(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(Ce, Ke) of sample k per learned axis (a pure function of k; the block reads it through its
        ``sample_parameters`` cache entry); raises ValueError naming the environment when Ce < 0 or Ke <= 0."""
        Ce, Ke = (np.asarray(v, dtype=float) for v in self.profile(k, self.n_axes))
        if not (np.all(Ce >= 0) and np.all(Ke > 0) and np.all(np.isfinite(Ce)) and np.all(np.isfinite(Ke))):
            raise ValueError(f"environment: the medium needs Ce >= 0 and Ke > 0, got Ce = {Ce.tolist()}, "
                             f"Ke = {Ke.tolist()} at sample k = {k}")
        return Ce, Ke

    def _read_only_parameters(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        Ce, Ke = self.parameters(k)
        Ce.setflags(write=False)
        Ke.setflags(write=False)
        return Ce, Ke

    def evaluate(self, time: float, state) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x (n_a,), xdot (n_a,), f (3,) world, J^T f (n_v,)) at ``time`` [s] and plant ``state``."""
        return self._medium(self._sample_parameters(sample_index(time, self.T)), state)

    def _medium(self, parameters: tuple[np.ndarray, np.ndarray], state) -> tuple:
        """:meth:`evaluate` with the sample's (Ce, Ke) given."""
        Ce, Ke = parameters
        p, J = self.kinematics.evaluate(state)
        J = J[self.index]
        x = p[self.index] - self.p_rest[self.index]
        xdot = J @ np.asarray(state[self.kinematics.nq:], dtype=float)
        f_axes = kelvin_voigt_force(x, xdot, Ce, Ke)
        force = np.zeros(3)
        force[self.index] = f_axes
        return x, xdot, force, J.T @ f_axes

    def _calc_contact(self, context: Context, value: AbstractValue) -> None:
        value.set_value(self.evaluate(context.get_time(), self._state.Eval(context)))

    def _contact(self, context: Context) -> tuple:
        return self._contact_entry.Eval(context)

    def _calc_parameters(self, context: Context, output: BasicVector) -> None:
        Ce, Ke = self._sample_parameters(sample_index(context.get_time(), self.T))
        output.SetFromVector(np.concatenate([Ce, Ke]))


__all__ = ["ContactMedium", "FrameKinematics", "axis_indices", "frame_by_name"]
