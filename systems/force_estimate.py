"""The force a Panda measures: the external force estimated from joint torques and the nominal model.

A Panda has no wrist sensor by default: libfranka reports the external wrench estimated from its
joint torque sensors and its dynamic model. Here, with ``tau_J`` the measured joint torque (the
actuation, plus sensor noise) and the *nominal* model's inverse dynamics::

    tau_model(q, v, vdot) = M_hat(q) vdot + c_hat(q, v) - tau_g_hat(q) + B_hat v       (n,) [N m]
    tau_ext               = tau_model(q, v, vdot) - tau_J                              (n,)
    f_hat                 = pinv(J(q)^T) tau_ext                                       (3,) [N], world

(J the translational Jacobian of the contact frame of the nominal model; M_hat, c_hat, tau_g_hat,
B_hat its mass matrix, bias term, gravity generalised force and joint damping). Without model
error, noise or other external torques f_hat is the true contact force; the true arm's model error,
an unmodelled payload and the joint disturbance d(t) appear as a pose-dependent force offset, as on
the real robot (franka_ros issue 404: 1-2 N with no load).

Per sample (as :class:`systems.sensors.AveragingForceSensor`) the block reports the average of f_hat
over [(k-1)T, kT]: Drake's ``InverseDynamics`` of the nominal plant and an ``Integrator`` give the
exact mean of tau_ext over the sample (C++ at every integrator stage, no Python), and the block maps it
at kT with the mean of pinv(J^T) at the sample's two ends::

    f_avg(k) = 1/2 (P0 + P1) tau_mean

with P0, P1 = pinv(J^T) at (k-1)T and kT and tau_mean = (1/T) integral tau_ext dt over the sample
(exact: integrated as a continuous state). It differs from the mean of f_hat = P tau_ext by
(1/T) integral (P - P_mean)(tau_ext - tau_mean) dt plus P's curvature, second order in the sample's
motion (P moves by ~1e-3 of itself in a sample of the Panda's contact run; measured on its default
run against the mean of f_hat integrated at every stage: <= 6.8e-4 N in the first 0.1 s of
approach, <= 1.9e-4 N after 1 s, median 3e-5 N, on forces up to 15 N; docs/performance.md),
plus the joint-torque
noise ``noise_std`` n(k) [N m] (per joint, mapped by pinv(J^T) at kT; n(k) from the sequence of
the context, ``systems.sampling.ContextSeed``: the constructor's seed in a default context), through the
first-order low-pass a Panda driver applies (libfranka's ``lowpassFilter``, 100 Hz cut-off by
default): ``y(k) = y(k-1) + a (f(k) - y(k-1))``, ``a = 1 - exp(-2 pi f_c T)``.
"""
from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.tree import JointIndex
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.framework import BasicVector, Context, Diagram, DiscreteValues, LeafSystem, ValueProducer
from pydrake.systems.primitives import Adder, Gain, Integrator

from systems.arm import PlantScratch
from systems.contact_learning import AXIS_NAMES
from systems.contact_medium import FrameKinematics, axis_indices
from systems.environment import sample_index
from systems.sampling import ContextSeed, build_seeded
from systems.sensors import sensor_draw
from systems.validation import require_nonnegative, require_positive

PANDA_FILTER_CUTOFF_HZ = 100.0          # libfranka's kDefaultCutoffFrequency


def force_from_joint_torque(J: np.ndarray, tau_ext: np.ndarray) -> np.ndarray:
    """``f = pinv(J^T) tau_ext``: the force (3,) [N] at the frame whose torque is closest to tau_ext (n,)."""
    return np.linalg.pinv(np.asarray(J, dtype=float).T) @ np.asarray(tau_ext, dtype=float)


def frame_force(kinematics: FrameKinematics, state, tau_ext) -> np.ndarray:
    """``f = pinv(J(q)^T) tau_ext`` (3,) [N] (world) with J the translational Jacobian (3, n_v) of
    ``kinematics``' frame at the plant state ``state`` [q; v] and ``tau_ext`` (n_v,) [N m]: the one
    mapping of a joint torque to a frame force (this module's estimate, and the LCM controller's
    reading of ``joint_torque_external``, ``systems.panda_lcm.ExternalTorqueForce``)."""
    _, J = kinematics.evaluate(state)
    return force_from_joint_torque(J, tau_ext)


def low_pass_coefficient(cutoff_hz: float, T: float) -> float:
    """``a = 1 - exp(-2 pi f_c T)`` of the first-order filter ``y += a (x - y)`` sampled at T [s]."""
    return 1.0 - math.exp(-2.0 * math.pi * float(require_positive("cutoff_hz", cutoff_hz)) * float(T))


class NominalInverseDynamics:
    """``tau_model(q, v, vdot)`` of a plant (the controller's nominal model): a pure function of its
    arguments, evaluated in this thread's scratch context (:class:`systems.arm.PlantScratch`)."""

    def __init__(self, plant):
        self.plant = plant
        self._scratch = PlantScratch(plant)
        self.nq, self.nv = plant.num_positions(), plant.num_velocities()
        context = self._scratch.context()
        damping = np.zeros(self.nv)
        for index in range(plant.num_joints()):
            joint = plant.get_joint(JointIndex(index))
            if joint.num_velocities() > 0:
                start = joint.velocity_start()
                damping[start:start + joint.num_velocities()] = joint.GetDampingVector(context)
        damping.setflags(write=False)
        self.damping = damping

    def __call__(self, q, v, vdot) -> np.ndarray:
        """(n_v,) [N m]: M vdot + c(q, v) - tau_g(q) + B v."""
        plant, context = self.plant, self._scratch.context()
        plant.SetPositions(context, np.asarray(q, dtype=float))
        plant.SetVelocities(context, np.asarray(v, dtype=float))
        M = plant.CalcMassMatrix(context)
        return (M @ np.asarray(vdot, dtype=float) + plant.CalcBiasTerm(context)
                - plant.CalcGravityGeneralizedForces(context) + self.damping * np.asarray(v, dtype=float))


def joint_torque_pinv(kinematics: FrameKinematics, state) -> np.ndarray:
    """``pinv(J(q)^T)`` (3, n_v): the map of a joint torque to the frame force (:func:`frame_force`)."""
    _, J = kinematics.evaluate(state)
    return np.linalg.pinv(np.asarray(J, dtype=float).T)


class _JointTorqueEstimateCore(LeafSystem):
    """The per-sample block of :class:`JointTorqueForceEstimate` (its arguments): inputs ``state``,
    ``integral`` I(t) = integral of tau_model - tau_J [N m s] (the estimate's Drake chain, evaluated at
    the integrator's stages in C++), ``seed_draw`` (1); discrete state [I((k-1)T) (n_v), pinv(J^T) at
    (k-1)T (3 n_v), filtered reading (3)], then the seed latch. No continuous state and no callback at
    the integrator's stages."""

    def __init__(self, nominal_plant, frame_name: str, T: float, noise_std: float, seed: int, cutoff_hz: float,
                 axes, draw: float):
        super().__init__()
        self.T = float(require_positive("T", T))
        self.noise_std = float(require_nonnegative("faults.joint_torque_noise_std", noise_std))
        self.a = low_pass_coefficient(cutoff_hz, self.T)
        self.kinematics = FrameKinematics(nominal_plant, frame_name)
        self.model = NominalInverseDynamics(nominal_plant)
        self.index = axis_indices(axes)
        nq, nv = self.kinematics.nq, self.kinematics.nv
        self._state = self.DeclareVectorInputPort("state", nq + nv)
        self._integral = self.DeclareVectorInputPort("integral", nv)
        self._memory = self.DeclareDiscreteState(np.zeros(nv + 3 * nv + 3))
        self._seed = ContextSeed(self, seed, draw)
        self.DeclarePeriodicDiscreteUpdateEvent(self.T, 0.0, self._update)
        self._pinv = self.DeclareCacheEntry(
            "pinv", ValueProducer(allocate=lambda: AbstractValue.Make(np.zeros((3, nv))), calc=self._calc_pinv),
            prerequisites_of_calc={self._state.ticket()})
        average = {self._integral.ticket(), self.xd_ticket(), self.time_ticket(), self._pinv.ticket()}
        tickets = average | set(self._seed.tickets())
        self._average = self.DeclareVectorOutputPort("average_force", 3, self._calc_average,
                                                     prerequisites_of_calc=average)
        self._measured = self.DeclareVectorOutputPort("measured_force", 3, self._calc_measured,
                                                      prerequisites_of_calc=tickets)
        self.DeclareVectorOutputPort("axis_force", len(self.index),
                                     lambda c, o: o.SetFromVector(self._measured.Eval(c)[self.index]),
                                     prerequisites_of_calc=tickets)

    def instantaneous(self, state, vdot, tau_J) -> np.ndarray:
        """f_hat (3,) [N] at one instant: pinv(J^T) (tau_model(q, v, vdot) - tau_J)."""
        nq = self.kinematics.nq
        return frame_force(self.kinematics, state, self.model(state[:nq], state[nq:], vdot) - np.asarray(tau_J, float))

    def _calc_pinv(self, context: Context, value: AbstractValue) -> None:
        value.set_value(joint_torque_pinv(self.kinematics, self._state.Eval(context)))

    def _calc_average(self, context: Context, output: BasicVector) -> None:
        """Eq. of the module docstring at kT: the mean of pinv(J^T) at the sample's two ends times the
        sample's mean of tau_model - tau_J (exact: integrated)."""
        if sample_index(context.get_time(), self.T) == 0:
            output.SetFromVector(np.zeros(3))
            return
        nv = self.kinematics.nv
        memory = context.get_discrete_state(self._memory).value()
        mean_pinv = 0.5 * (memory[nv:4 * nv].reshape(3, nv) + self._pinv.Eval(context))
        output.SetFromVector(mean_pinv @ ((self._integral.Eval(context) - memory[:nv]) / self.T))

    def _calc_measured(self, context: Context, output: BasicVector) -> None:
        k = sample_index(context.get_time(), self.T)
        previous = context.get_discrete_state(self._memory).value()[-3:]
        if k == 0:
            output.SetFromVector(previous)
            return
        reading = self._average.Eval(context)
        if self.noise_std > 0:
            noise, _ = sensor_draw(self._seed.key(context), self.kinematics.nv, k - 1)   # the averaged sample's draw
            reading = reading + self._pinv.Eval(context) @ (self.noise_std * noise)
        output.SetFromVector(previous + self.a * (reading - previous))

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        discrete_state.set_value(self._memory, np.concatenate([self._integral.Eval(context),
                                                               self._pinv.Eval(context).reshape(-1),
                                                               self._measured.Eval(context)]))


def _estimate_chain(nominal_plant):
    """``wire`` of :func:`systems.sampling.build_seeded`: tau_model(q, v, vdot) by Drake's
    ``InverseDynamics`` of the nominal plant (C++; M vdot + c - tau_g + B v, the same terms as
    :class:`NominalInverseDynamics`), minus tau_J, integrated by an ``Integrator`` into the core's
    ``integral``: the estimate's work at the integrator's stages, without Python."""
    def wire(builder, core) -> dict:
        nv = core.kinematics.nv
        model = builder.AddNamedSystem("inverse_dynamics", InverseDynamics(
            nominal_plant, InverseDynamics.InverseDynamicsMode.kInverseDynamics))
        difference = builder.AddNamedSystem("external_torque", Adder(2, nv))
        negate = builder.AddNamedSystem("negate_joint_torque", Gain(-1.0, nv))
        integral = builder.AddNamedSystem("integral", Integrator(nv))
        builder.Connect(model.get_output_port(), difference.get_input_port(0))
        builder.Connect(negate.get_output_port(), difference.get_input_port(1))
        builder.Connect(difference.get_output_port(), integral.get_input_port())
        builder.Connect(integral.get_output_port(), core.GetInputPort("integral"))
        return {"state": [core.GetInputPort("state"), model.get_input_port_estimated_state()],
                "acceleration": [model.get_input_port_desired_acceleration()],
                "joint_torque": [negate.get_input_port()]}
    return wire


class JointTorqueForceEstimate(Diagram):
    """External force at ``frame_name`` from joint torques and the nominal model (module docstring).

    Args:
        nominal_plant: the controller's model (finalized).
        frame_name: the contact frame.
        T: sample period [s].
        noise_std: joint-torque noise of the sample's reading [N m] (``faults.joint_torque_noise_std``).
        seed: noise sequence in a default context (``faults.seed``).
        cutoff_hz: the driver's low-pass cut-off [Hz].
        axes: the learned axes reported on ``axis_force``.

    Inputs ``state`` [q; v] and ``acceleration`` vdot (the true arm's), ``joint_torque`` tau_J (n).
    Outputs at kT for the interval [(k-1)T, kT]: ``measured_force`` (3) [N] world, ``axis_force``
    (n_a), ``average_force`` (3) (the noise-free average of f_hat, before the filter).
    A Diagram of Drake's ``InverseDynamics`` (nominal plant), an ``Adder`` and an ``Integrator``
    (continuous state: the integral of tau_model - tau_J (n_v)), the leaf block ``estimate``
    (:attr:`core`; discrete state [integral at (k-1)T (n_v), pinv(J^T) at (k-1)T (3 n_v), filtered
    reading (3)], then the seed latch) and its seed source (``systems.sampling.build_seeded``): the noise n(k) is that of the sequence key of the
    context (``systems.sensors.sensor_draw``), the constructor's ``seed`` in a default context,
    another one per ``SetRandomContext(context, RandomGenerator(s))``, as the force sensors.
    """

    def __init__(self, nominal_plant, frame_name: str, T: float, noise_std: float = 0.0, seed: int = 0,
                 cutoff_hz: float = PANDA_FILTER_CUTOFF_HZ, axes=AXIS_NAMES):
        super().__init__()
        core = build_seeded(self, lambda draw: _JointTorqueEstimateCore(nominal_plant, frame_name, T, noise_std, seed,
                                                                         cutoff_hz, axes, draw),
                            ("state", "acceleration", "joint_torque"), ("measured_force", "axis_force", "average_force"),
                            "estimate", wire=_estimate_chain(nominal_plant))
        self._nominal_plant = nominal_plant        # Drake's InverseDynamics keeps a C++ reference only
        self.core = core
        self.T, self.noise_std, self.a, self.kinematics, self.model, self.index = (
            core.T, core.noise_std, core.a, core.kinematics, core.model, core.index)

    def instantaneous(self, state, vdot, tau_J) -> np.ndarray:
        """f_hat (3,) [N] at one instant (:meth:`_JointTorqueEstimateCore.instantaneous`)."""
        return self.core.instantaneous(state, vdot, tau_J)


__all__ = ["JointTorqueForceEstimate", "NominalInverseDynamics", "PANDA_FILTER_CUTOFF_HZ", "force_from_joint_torque",
           "frame_force", "low_pass_coefficient"]
