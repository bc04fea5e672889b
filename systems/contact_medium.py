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
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import BasicVector, Context, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Demultiplexer, MatrixGain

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


class _MediumCore(LeafSystem):
    """The Python half of :class:`ContactMedium` (its arguments): input ``state`` [q; v]; output
    ``contact`` = [x (n_a); xdot (n_a); f (n_a); J^T f (n_v)], the one callback per integrator stage
    (one Drake output, cached per (time, state); the medium's other outputs are Drake selections of
    it), and ``parameters`` [Ce; Ke] (2 n_a) of the sample (time only)."""

    def __init__(self, plant, frame_name: str, p_rest, profile: Profile | None, T: float, axes):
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
        self._rest = self.p_rest[self.index].copy()
        self._state = self.DeclareVectorInputPort("state", nq + nv)
        # (Ce, Ke) of a sample k: a bounded memo of the pure function :meth:`parameters` (read at every
        # integrator stage; functools.lru_cache is thread-safe, the arrays read-only)
        self._sample_parameters = functools.lru_cache(maxsize=16)(self._read_only_parameters)
        self.DeclareVectorOutputPort("contact", 3 * n_a + nv, self._calc_contact,
                                     prerequisites_of_calc={self._state.ticket(), self.time_ticket()})
        self.DeclareVectorOutputPort("parameters", 2 * n_a, self._calc_parameters,
                                     prerequisites_of_calc={self.time_ticket()})

    def parameters(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(Ce, Ke) of sample k per learned axis (a pure function of k); raises ValueError naming the
        environment when Ce < 0 or Ke <= 0."""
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
        contact = self.contact(time, state)
        n_a = self.n_axes
        force = np.zeros(3)
        force[self.index] = contact[2 * n_a:3 * n_a]
        return contact[:n_a], contact[n_a:2 * n_a], force, contact[3 * n_a:]

    def contact(self, time: float, state) -> np.ndarray:
        """[x; xdot; f; J^T f] (3 n_a + n_v,) at ``time`` [s] and plant ``state`` [q; v]."""
        Ce, Ke = self._sample_parameters(sample_index(time, self.T))
        state = np.asarray(state, dtype=float)
        p, J = self.kinematics.evaluate(state)
        J = J[self.index]
        n_a = self.n_axes
        out = np.empty(3 * n_a + J.shape[1])
        x, xdot, f = out[:n_a], out[n_a:2 * n_a], out[2 * n_a:3 * n_a]
        np.subtract(p[self.index], self._rest, out=x)
        np.matmul(J, state[self.kinematics.nq:], out=xdot)
        f[:] = kelvin_voigt_force(x, xdot, Ce, Ke)
        np.matmul(J.T, f, out=out[3 * n_a:])
        return out

    def _calc_contact(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self.contact(context.get_time(), self._state.Eval(context)))

    def _calc_parameters(self, context: Context, output: BasicVector) -> None:
        Ce, Ke = self._sample_parameters(sample_index(context.get_time(), self.T))
        output.SetFromVector(np.concatenate([Ce, Ke]))


class ContactMedium(Diagram):
    """Kelvin-Voigt medium on the learned world axes at a frame of ``plant`` (module docstring).

    Args:
        plant: finalized MultibodyPlant whose state drives the block (its kinematics are used).
        frame_name: the contact frame (e.g. ``panda_hand_tcp``).
        p_rest: (3,) world rest point [m] (x = 0).
        profile: Ce(k), Ke(k) per learned axis (default eq. 69 at the paper's scale).
        T: sample period of the profile [s].
        axes: learned world axes, a subset of ("x", "y", "z").

    A Diagram of the leaf block ``medium`` (:attr:`core`, :class:`_MediumCore`: the one Python
    callback per integrator stage, computing x, xdot, f and J^T f together) and Drake selections of
    its output (``Demultiplexer``, ``MatrixGain``), so that the plant's J^T f and a sensor's
    integral of f cost one callback per stage between them.
    """

    def __init__(self, plant, frame_name: str, p_rest, profile: Profile | None = None, T: float = 0.01,
                 axes=AXIS_NAMES):
        super().__init__()
        core = _MediumCore(plant, frame_name, p_rest, profile, T, axes)
        n_a, nv = core.n_axes, core.kinematics.nv
        builder = DiagramBuilder()
        builder.AddNamedSystem("medium", core)
        split = builder.AddNamedSystem("contact_split", Demultiplexer([n_a, n_a, n_a, nv]))
        builder.Connect(core.GetOutputPort("contact"), split.get_input_port())
        world = builder.AddNamedSystem("force_world", MatrixGain(np.eye(3)[:, core.index]))
        builder.Connect(split.get_output_port(2), world.get_input_port())
        builder.ExportInput(core.GetInputPort("state"), "state")
        for port, name in ((split.get_output_port(3), "generalized_force"), (world.get_output_port(), "force"),
                           (split.get_output_port(2), "axis_force"), (split.get_output_port(0), "penetration"),
                           (split.get_output_port(1), "velocity"), (core.GetOutputPort("parameters"), "parameters")):
            builder.ExportOutput(port, name)
        builder.BuildInto(self)
        self.core = core
        self.profile, self.T, self.p_rest, self.axes, self.index, self.n_axes, self.kinematics = (
            core.profile, core.T, core.p_rest, core.axes, core.index, core.n_axes, core.kinematics)

    def parameters(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(Ce, Ke) of sample k per learned axis (:meth:`_MediumCore.parameters`)."""
        return self.core.parameters(k)

    def evaluate(self, time: float, state) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x (n_a,), xdot (n_a,), f (3,) world, J^T f (n_v,)) at ``time`` [s] and plant ``state``."""
        return self.core.evaluate(time, state)


__all__ = ["ContactMedium", "FrameKinematics", "axis_indices", "frame_by_name"]
