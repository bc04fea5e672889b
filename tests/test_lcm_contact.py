"""Contact mode over LCM (docs/hardware.md "Contact mode over LCM"): the station's published
``joint_torque_external``, the controller's reading of it, and the lock-step against the single diagram.

References: closed forms and numpy on a fixed state (Kelvin-Voigt force of eq. 69's damping, d(t),
finite-difference Jacobians, the true and nominal models' dynamics terms); the single robot contact
diagram (``run_contact_once``: the same blocks with the true plant in the loop, no messages, no
``CommandSafety``) for the lock-step. ``memq://`` only.
"""
from __future__ import annotations

import dataclasses

import math

import numpy as np
import pytest
from drake import lcmt_panda_status
from pydrake.lcm import DrakeLcm
from pydrake.multibody.tree import JointIndex

from diagrams.wiring.robot_contact import robot_contact_scenario
from diagrams.wiring.lcm_contact_controller import reading_conventions
from diagrams.wiring.station import build_station
from diagrams.config import config_from_dict
from diagrams.run.contact_run import run_contact_once
from diagrams.run.lockstep import LcmEpisodes, transport_metrics
from diagrams.run.lockstep_contact import run_lcm_contact_once
from diagrams.run.scenario import check_scenario
from diagrams.run.simulate import held_rows
from systems.panda_lcm import STATUS_CHANNEL, ExternalTorqueForce
from systems.panda_stops import ForceSignError, JointLimitError
from tests.robots import needs_panda

# a fixed design (tests/conftest.py): the Panda cascade's calibrated bounds (docs/robots.md)
FRAME = "panda_hand_tcp"
# the CommandSafety limits lifted far above any torque of these runs (the single diagram has none)
LIFTED = (np.full(7, 1e12), 1e12)


@pytest.fixture(scope="module")
def panda(panda_design):
    config = robot_contact_scenario("panda", duration=2.0, seed=0)
    return (config, *panda_design)


def _position(plant, context, q) -> np.ndarray:
    plant.SetPositions(context, q)
    return np.asarray(plant.GetFrameByName(FRAME).CalcPoseInWorld(context).translation(), dtype=float)


def _fd_jacobian(plant, q, h: float = 1e-6) -> np.ndarray:
    """(3, n) central differences of the frame origin's world position (truncation ~h^2, round-off ~1e-10)."""
    context = plant.CreateDefaultContext()
    columns = [(_position(plant, context, q + h * e) - _position(plant, context, q - h * e)) / (2 * h)
               for e in np.eye(len(q))]
    return np.array(columns).T


def _dynamics_terms(plant, q, v, vdot) -> np.ndarray:
    """M(q) vdot + c(q, v) - tau_g(q) + B v of ``plant`` (B from its joints' damping)."""
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    plant.SetVelocities(context, v)
    damping = np.zeros(plant.num_velocities())
    for index in range(plant.num_joints()):
        joint = plant.get_joint(JointIndex(index))
        if joint.num_velocities() > 0:
            damping[joint.velocity_start():joint.velocity_start() + joint.num_velocities()] = \
                joint.GetDampingVector(context)
    return (plant.CalcMassMatrix(context) @ vdot + plant.CalcBiasTerm(context)
            - plant.CalcGravityGeneralizedForces(context) + damping * v)


def _published_status(station, context, lcm) -> lcmt_panda_status:
    received = []
    subscription = lcm.Subscribe(STATUS_CHANNEL, lambda data: received.append(lcmt_panda_status.decode(data)))
    station.publish_status(context)
    lcm.HandleSubscriptions(0)
    del subscription
    assert len(received) == 1
    return received[0]


@needs_panda
def test_station_publishes_the_robots_estimate_of_the_external_torque(panda):
    """On a fixed state (q off q0, moving, sample k = 3, no command: the driver's gravity + damping):

    1. the estimate's integrand (its Drake ``Integrator``'s derivative) tau_ext = J_true^T f + d(t) + the
       model error's share, with f = -(Ce(k) xdot + Ke x) (eq. 69), d(t) = offset + amplitude
       sin(2 pi 0.2 t) and the share (M_hat - M) vdot + (c_hat - c) - (g_hat - g) + (B_hat - B) v of
       the true and nominal models;
    2. the status on the wire carries -J_hat(q)^T y (drake-franka-driver's sign: Drake's manipulation/README,
       "Panda ... negated"), y = y_prev + a (average - y_prev) (a = 1 - exp(-2 pi 100 T)), J_hat by finite
       differences of the nominal model's FK; the sample's mean torque J_hat^T average and pinv(J_hat^T)
       at both ends of the sample set in the estimate's state, so its average (the mean of pinv(J^T)
       at the ends times the mean torque) is ``average``;
    3. the controller's reading (its sign conversion, then ``ExternalTorqueForce``) recovers y from it.
    Tolerance 1e-7 (N m and N): round-off of the Jacobians by central differences (~1e-9) and of
    M vdot after the plant's forward dynamics (~1e-10 on torques of ~50 N m)."""
    config, robot, _, _ = panda
    config = config_from_dict(type(config), {"faults": {"joint_torque_noise_std": 0.0}}, base=config)
    lcm = DrakeLcm("memq://")
    station = build_station(config, robot, lcm, mode="contact")
    T, k = config.T, 3
    q = robot.q0 + np.array([0.02, -0.03, 0.01, 0.04, -0.02, 0.03, 0.01])
    v = np.array([0.05, -0.04, 0.03, 0.06, -0.02, 0.04, -0.01])
    context = station.diagram.CreateDefaultContext()
    context.SetTime(k * T)
    plant_context = station.plant.GetMyMutableContextFromRoot(context)
    station.plant.SetPositions(plant_context, q)
    station.plant.SetVelocities(plant_context, v)
    estimate = station.contact.estimate.core                         # the leaf block (its seed source aside)
    estimate_context = estimate.GetMyMutableContextFromRoot(context)
    integral = station.contact.estimate.GetSubsystemByName("integral")   # Drake Integrator of tau_ext
    integral_context = integral.GetMyMutableContextFromRoot(context)
    average, y_prev = np.array([1.5, -2.0, 3.0]), np.array([0.5, 0.25, -1.0])
    J_hat = _fd_jacobian(robot.nominal_plant, q)
    integral_context.SetContinuousState(T * (J_hat.T @ average))    # the integral over [(k-1)T, kT]
    # group 0: [I((k-1)T) (7); pinv(J^T) at (k-1)T (3 x 7); y(k-1)]
    estimate_context.SetDiscreteState(0, np.concatenate([np.zeros(7), np.linalg.pinv(J_hat.T).reshape(-1), y_prev]))

    # 1. the integrand against the closed forms
    environment = config.environment
    Ce = environment.Ce_offset + environment.Ce_amplitude * math.sin(environment.Ce_rate * k)
    nominal_context = robot.nominal_plant.CreateDefaultContext()
    p_rest = _position(robot.nominal_plant, nominal_context, robot.q0)
    true_context = robot.true_plant.CreateDefaultContext()
    J_true = _fd_jacobian(robot.true_plant, q)
    x = _position(robot.true_plant, true_context, q) - p_rest
    f = -(Ce * (J_true @ v) + environment.Ke * x)
    d = (np.broadcast_to(robot.config.disturbance_offset, 7)
         + np.broadcast_to(robot.config.disturbance_amplitude, 7) * math.sin(2 * math.pi * 0.2 * k * T))
    vdot = station.plant.get_generalized_acceleration_output_port().Eval(plant_context)
    share = _dynamics_terms(robot.nominal_plant, q, v, vdot) - _dynamics_terms(robot.true_plant, q, v, vdot)
    tau_ext = J_true.T @ f + d + share
    integrand = integral.EvalTimeDerivatives(integral_context).CopyToVector()
    assert np.linalg.norm(share) > 0.1 and np.linalg.norm(f) > 1.0   # the model error and the medium both act
    np.testing.assert_allclose(integrand, tau_ext, rtol=0, atol=1e-7)
    np.testing.assert_allclose(estimate.GetOutputPort("average_force").Eval(estimate_context), average, rtol=0,
                               atol=1e-7)

    # 2. the published joint torque
    a = 1.0 - math.exp(-2.0 * math.pi * 100.0 * T)
    y = y_prev + a * (average - y_prev)
    status = _published_status(station, context, lcm)
    np.testing.assert_allclose(status.joint_position, q, rtol=0, atol=0)
    np.testing.assert_allclose(status.joint_torque_external, -(J_hat.T @ y), rtol=0, atol=1e-7)

    # 3. the controller's reading: the Panda's sign converted back, then pinv(J_hat^T)
    reader = ExternalTorqueForce(robot.nominal_plant, FRAME)
    reader_context = reader.CreateDefaultContext()
    reader.GetInputPort("state").FixValue(reader_context, np.concatenate([status.joint_position,
                                                                          status.joint_velocity]))
    drake_sign = reading_conventions(config).to_drake(status.joint_torque_external)
    reader.GetInputPort("joint_torque_external").FixValue(reader_context, drake_sign)
    np.testing.assert_allclose(reader.GetOutputPort("measured_force").Eval(reader_context), y, rtol=0, atol=1e-7)


@needs_panda
def test_contact_lockstep_is_the_single_diagram_with_the_limits_lifted(panda):
    """2 s, seed 0, the learned loop (the single diagram without its oracle twin: the same continuous
    states, so both integrators take the same steps). The transport adds no delay and the status
    carries J_hat^T f_hat, so the only differences are round-off (pinv(J^T) J^T: ~1e-15 x cond(J)
    relative) carried through the closed loop: bounds 1e-9 (m, rad, N, and dimensionless K) against
    signals of 1e-2 m, 0.1 rad, 1-40 N; measured 4e-15 m, 7e-15 rad, 3e-11 N. A one-sample
    delay of the force moves fm by > 1 N."""
    config, robot, model, design = panda
    reference = run_contact_once(config, config.contact, design, model, "dob", include_oracle=False, robot=robot)
    episodes = LcmEpisodes()
    result = run_lcm_contact_once(config, config.contact, design, model, "dob", include_oracle=False, robot=robot,
                                  episodes=episodes, safety_limits=LIFTED)
    single, lcm = reference.loops["learned"], result.loops["learned"]
    assert lcm.x.shape == single.x.shape == (200, 3)
    assert np.max(np.abs(single.x)) > 5e-3 and np.max(np.abs(single.fe_measured)) > 1.0   # it moves, it pushes
    for name in ("x", "xr", "fe", "fe_measured", "gain", "exploration"):
        np.testing.assert_allclose(getattr(lcm, name), getattr(single, name), rtol=0, atol=1e-9, err_msg=name)
    np.testing.assert_allclose(lcm.joint.q, single.joint.q, rtol=0, atol=1e-9)
    np.testing.assert_allclose(result.oracle_gain, reference.oracle_gain, rtol=0, atol=0)
    transport = transport_metrics(episodes.last)
    assert transport["status_messages"] == transport["command_messages"] == 201     # >= duration / T, k = 0..200
    assert transport["commands_dropped"] == 0 and transport["max_status_age_s"] == 0.0


@needs_panda
def test_the_oracle_twin_over_lcm_is_the_single_diagrams_twin(panda):
    """The twin on a station of its own, its controller replaying the learned episode's e(k), against the
    single diagram's twin (2 s, limits lifted). The single diagram integrates both plants with one
    error-controlled RK3 (``integrator_accuracy`` 1e-6), the lock-step each alone: their steps differ, so
    the bounds are the integrator's: 1e-6 x the states (q, v of order 1 -> 1e-6 rad; x, xr 1e-6 m) and
    fe = Ke dx + Ce dxdot -> 1e-3 N (Ke = 500 N/m x 1e-6 m + Ce <= 18 N s/m x 1e-6 m/s; fm is the same force
    through the estimate); measured 9e-10 m, 5e-9 rad, 8e-6 N. The replayed exploration equals the learner's
    to the same level; a one-sample shift of it moves xr by more than 1e-6 m."""
    config, robot, model, design = panda
    reference = run_contact_once(config, config.contact, design, model, "dob", include_oracle=True, robot=robot)
    episodes = LcmEpisodes()
    result = run_lcm_contact_once(config, config.contact, design, model, "dob", include_oracle=True, robot=robot,
                                  episodes=episodes, safety_limits=LIFTED)
    single, lcm = reference.loops["oracle"], result.loops["oracle"]
    assert np.max(np.abs(single.x)) > 5e-3 and np.max(np.abs(single.exploration)) > 1e-3
    for name, bound in (("x", 1e-6), ("xr", 1e-6), ("exploration", 1e-6), ("fe", 1e-3), ("fe_measured", 1e-3)):
        np.testing.assert_allclose(getattr(lcm, name), getattr(single, name), rtol=0, atol=bound, err_msg=name)
    np.testing.assert_allclose(lcm.gain, single.gain, rtol=0, atol=1e-9)   # the oracle of (Ce(k), Ke): exact
    np.testing.assert_allclose(lcm.joint.q, single.joint.q, rtol=0, atol=1e-6)
    transport = transport_metrics(episodes.last)
    assert set(transport["per_controller"]) == {"dob", "oracle"}
    assert transport["per_controller"]["oracle"]["status_messages"] == 201
    assert transport["per_controller"]["oracle"]["commands_dropped"] == 0


@needs_panda
def test_contact_lockstep_with_the_panda_limits_differs_by_the_safety_rule_only(panda):
    """With the robot's limits (franka_ros's 10 N m per 10 ms sample, the URDF's effort) the raw contact
    transient's first torques are rate-limited (without the reference smoother and the force feed-forward
    filter of the robot contact defaults the DOB asks for ~50 N m per sample, docs/hardware.md): every
    command the station received is exactly the controller's torque through the rule
    clip(clip(tau(k), c(k-1) - 10, c(k-1) + 10), -effort, effort), c(-1) = G_hat(q0); and it clips. Then
    joint 2 passes 90 % of its URDF velocity limit (2.175 rad/s): ``JointLimitError``, and the rule's
    commands up to the stop are the ones checked."""
    config, robot, model, design = panda
    config = dataclasses.replace(config, contact=dataclasses.replace(
        config.contact, reference_filter_hz=None, feedforward_filter_hz=None))
    episodes = LcmEpisodes()
    with pytest.raises(JointLimitError, match="joint 2 at v = ") as raised:
        run_lcm_contact_once(config, config.contact, design, model, "dob", include_oracle=False, duration=0.2,
                             robot=robot, episodes=episodes)
    step = raised.value.lockstep
    stop_k = int(round(raised.value.time / config.T))
    assert 2.175 * 0.9 < abs(float(step.station_log().v[stop_k, 1])) and stop_k >= 3
    tau = held_rows(step.controller.torque_log, step.controller_context, stop_k)   # row k: computed at kT
    received = step.station_log().tau_received[1:stop_k + 1]          # row k + 1: the command of k
    rate, effort = 1000.0 * config.T, robot.tau_limits
    previous = model.gravity_torque(robot.q0)
    clipped = 0
    for k in range(stop_k):
        expected = np.clip(np.clip(tau[k], previous - rate, previous + rate), -effort, effort)
        np.testing.assert_allclose(received[k], expected, rtol=0, atol=1e-12, err_msg=f"sample {k}")
        clipped += int(np.any(np.abs(expected - tau[k]) > 1e-9))
        previous = received[k]
    assert clipped >= 3


@needs_panda
def test_check_scenario_accepts_lcm_contact_on_the_panda_and_refuses_the_sensor(panda):
    config = panda[0]
    check_scenario(config, "contact", "all", "lcm")
    sensor = config_from_dict(type(config), {"contact": {"force_source": "sensor"}}, base=config)
    with pytest.raises(ValueError, match=r"^contact\.force_source: over LCM"):
        check_scenario(sensor, "contact", "all", "lcm")
    check_scenario(sensor, "contact", "all", "diagram")
    late = config_from_dict(type(config), {"hardware": {"force_sign_check_s": 5.0}}, base=config)
    with pytest.raises(ValueError, match=r"^hardware\.force_sign_check_s: the force's sign check must end before"):
        check_scenario(late, "contact", "all", "lcm")
    two_link = robot_contact_scenario("panda", duration=2.0)
    two_link = config_from_dict(type(config), {"robot": {"preset": "two_link"}}, base=two_link)
    with pytest.raises(ValueError, match=r"^transport: 'lcm'"):
        check_scenario(two_link, "contact", "all", "lcm")


def test_the_sign_check_sees_the_stiffness_not_the_offset():
    """``ForceSignCheck`` on synthetic data: a tool moving 6 mm into a medium of Ke = 500 N/m with an
    offset of -11 N (an unmodelled weight in the estimate, present from the reference sample 1 on) and
    noise 0.5 N passes; the same force with the wrong sign fails at the end of the window, naming the
    axes; no motion fails (no evidence)."""
    from systems.force_sign_check import ForceSignCheck

    T, window = 0.01, 1.0
    rng = np.random.default_rng(3)
    k = np.maximum(np.arange(120) - 1, 0)   # at rest at samples 0 and 1, then in
    x = 0.006 * (1.0 - np.exp(-k * T / 0.05))[:, None] * np.ones((1, 3))
    f = -500.0 * x + np.array([0.5, 0.2, -11.0]) + 0.5 * rng.standard_normal(x.shape)

    def run(xs, fs):
        check = ForceSignCheck(3, T, window, 1e-3, ("x", "y", "z"))
        context = check.CreateDefaultContext()
        for i in range(len(xs)):
            context.SetTime(i * T)
            check.GetInputPort("penetration").FixValue(context, xs[i])
            check.GetInputPort("force").FixValue(context, fs[i])
            context.SetDiscreteState(check.EvalUniquePeriodicDiscreteUpdate(context).value())
        return check, context

    check, context = run(x, f)
    assert check.GetOutputPort("stop_request").Eval(context)[0] == 0.0 and check.problem(context) is None
    stiffness = check.GetOutputPort("apparent_stiffness").Eval(context)
    # -S/Q recovers Ke = 500 N/m within the noise of the reference reading f(1): 0.5 N / x ~ 6 mm ~ 83 N/m
    # per sigma (the sum over the other samples adds ~8 N/m); 5 sigma
    assert np.all(np.abs(stiffness - 500.0) < 420.0), stiffness
    check, context = run(x, -f)
    assert check.GetOutputPort("stop_request").Eval(context)[0] == 5.0
    assert "axis x:" in check.problem(context) and "axis z:" in check.problem(context)
    check, context = run(np.zeros_like(x), f)
    assert "moved less than hardware.force_sign_min_travel_m" in check.problem(context)
    check, context = run(x[:50], -f[:50])   # before the window ends: no verdict yet
    assert check.GetOutputPort("stop_request").Eval(context)[0] == 0.0


@needs_panda
def test_the_published_torque_is_minus_jt_f_and_the_wrong_sign_stops_the_run(panda):
    """2 s of the contact lock-step with the Panda's limits: the station publishes -J^T f_hat (the
    driver's sign) and the controller's reading agrees: the run's own check (J of panda_hand_tcp at the
    logged q, ``transport["external_torque_check"]``) within 5 %, J here by central differences; the sign
    check passes (K_apparent > 0 on every axis). Read with ``hardware.external_torque_sign = 1`` (Drake's
    sign, wrong for the Panda) the force pushes along the penetration: ``ForceSignError`` at the end of the
    1 s window, before the learner's 4 s warm-up; the station runs on to the end."""
    config, robot, model, design = panda
    episodes = LcmEpisodes()
    run_lcm_contact_once(config, config.contact, design, model, "dob", include_oracle=False, robot=robot,
                         episodes=episodes)
    step = episodes.last["dob"]
    check = transport_metrics(episodes.last)["per_controller"]["dob"]["external_torque_check"]
    assert check["within_tolerance"] and check["relative_error"] < 1e-9 and check["relative_error_with_drakes_sign"] > 1.9
    log = step.station_log()
    force = step.controller.contact.world_force_log.FindLog(step.controller_context).data().T
    for k in (50, 150):
        J = _fd_jacobian(robot.nominal_plant, log.q[k])
        np.testing.assert_allclose(log.tau_external[k], -J.T @ force[k], rtol=0, atol=1e-6)
    sign_check = step.controller.contact.sign_check
    stiffness = sign_check.GetOutputPort("apparent_stiffness").Eval(sign_check.GetMyContextFromRoot(step.controller_context))
    assert np.all(stiffness > 100.0), stiffness
    wrong = config_from_dict(type(config), {"hardware": {"external_torque_sign": 1}}, base=config)
    with pytest.raises(ForceSignError, match="does not oppose the penetration") as raised:
        run_lcm_contact_once(wrong, wrong.contact, design, model, "dob", include_oracle=False, robot=robot)
    # the check decides at 1.00 s, CommandSafety latches its request at the next sample
    assert raised.value.time == pytest.approx(wrong.hardware.force_sign_check_s + wrong.T) and raised.value.time < 2.0
    assert raised.value.lockstep.station_log().t[-1] == pytest.approx(2.0)
