"""Every configuration dataclass validates on construction; the message names the parameter, shows
the value and says what was expected (one row per case)."""
import dataclasses
import math

import pytest

from diagrams.config import (DisturbanceConfig, DobConfig, EnvironmentConfig, FaultConfig, PdConfig, ScenarioConfig,
                             config_from_dict)
from systems.arm import ArmParameters
from systems.exosystem import ExosystemConfig
from systems.qlearning import ExplorationConfig, LearnerConfig

NAN = math.nan


def scenario(**changes):
    return ScenarioConfig(**changes)


CASES = [
    # --- sample period, duration, integration --------------------------------------------------
    ("T zero", lambda: scenario(T=0.0), ValueError, r"T must be > 0, got 0"),
    ("T negative", lambda: scenario(T=-0.01), ValueError, r"T must be > 0, got -0\.01"),
    ("T NaN", lambda: scenario(T=NAN), ValueError, r"T must be finite, got nan"),
    ("T vector", lambda: scenario(T=(0.01, 0.01)), ValueError, r"T must be a scalar"),
    ("duration zero", lambda: scenario(duration=0.0), ValueError, r"duration must be > 0, got 0"),
    ("duration below T", lambda: scenario(duration=0.001), ValueError, r"duration must be >= T = 0\.01 s.*got 0\.001"),
    ("integrator accuracy", lambda: scenario(integrator_accuracy=0.0), ValueError, r"integrator_accuracy must be > 0"),
    ("filter negative", lambda: scenario(reference_filter_hz=-1.0), ValueError, r"reference_filter_hz must be > 0, got -1"),
    ("filter above Nyquist", lambda: scenario(reference_filter_hz=60.0), ValueError,
     r"reference_filter_hz must be below the Nyquist frequency 1/\(2T\) = 50 Hz, got 60"),
    ("max joint speed", lambda: scenario(max_joint_speed=0.0), ValueError, r"max_joint_speed must be > 0, got 0"),
    ("max wall", lambda: scenario(max_wall_s=-5.0), ValueError, r"max_wall_s must be > 0, got -5"),
    ("section type", lambda: scenario(dob=5.0), TypeError, r"dob must be a DobConfig, got float"),
    # --- arm (true and nominal) -----------------------------------------------------------------
    ("mass zero", lambda: ArmParameters(masses=(0.0, 1.0)), ValueError, r"masses\[0\] must be finite and > 0, got 0\.0"),
    ("mass negative", lambda: ArmParameters(masses=(1.0, -1.0)), ValueError, r"masses\[1\] must be finite and > 0, got -1\.0"),
    ("mass NaN", lambda: ArmParameters(masses=(NAN, 1.0)), ValueError, r"masses\[0\] must be finite and > 0, got nan"),
    ("inertia zero", lambda: ArmParameters(inertias=(0.003, 0.0)), ValueError, r"inertias\[1\] must be finite and > 0, got 0\.0"),
    ("length zero", lambda: ArmParameters(lengths=(0.0, 0.2)), ValueError, r"lengths\[0\] must be finite and > 0"),
    ("lengths shape", lambda: ArmParameters(lengths=(0.2,)), ValueError, r"lengths must have one entry per link \(2"),
    ("com outside link", lambda: ArmParameters(com_distances=(0.3, 0.1)), ValueError,
     r"com_distances\[0\] must be in \[0, lengths\[0\]\] = \[0, 0\.2\], got 0\.3"),
    ("gravity shape", lambda: ArmParameters(gravity=(0.0, -9.81)), ValueError, r"gravity must have 3 entries"),
    ("q0 NaN", lambda: ArmParameters(q0=(NAN, 1.0)), ValueError, r"q0 must be finite"),
    ("nominal joints", lambda: scenario(nominal_arm=ArmParameters(masses=(1.0,), lengths=(0.2,), com_distances=(0.1,),
                                                                  inertias=(0.003,), q0=(0.5,))),
     ValueError, r"nominal_arm must have as many joints as arm \(2\), got 1"),
    # --- learner ----------------------------------------------------------------------------------
    ("gamma one", lambda: LearnerConfig(gamma=1.0), ValueError, r"gamma must be in \(0, 1\), got 1"),
    ("gamma zero", lambda: LearnerConfig(gamma=0.0), ValueError, r"gamma must be in \(0, 1\), got 0"),
    ("gamma NaN", lambda: LearnerConfig(gamma=NAN), ValueError, r"gamma must be finite, got nan"),
    ("alpha zero", lambda: LearnerConfig(alpha=0.0), ValueError, r"alpha must be in \(0, 1\], got 0"),
    ("alpha above one", lambda: LearnerConfig(alpha=1.5), ValueError, r"alpha must be in \(0, 1\], got 1\.5"),
    ("S negative", lambda: LearnerConfig(S=-1.0), ValueError, r"S must be >= 0, got -1"),
    ("R zero", lambda: LearnerConfig(R=0.0), ValueError, r"R must be > 0, got 0"),
    ("R negative", lambda: LearnerConfig(R=-0.2), ValueError, r"R must be > 0, got -0\.2"),
    ("method", lambda: LearnerConfig(method="sarsa"), ValueError,
     r"method must be one of \['lstdq', 'vi_stat', 'paper', 'fixed'\], got 'sarsa'"),
    ("soft update", lambda: LearnerConfig(soft_update=1.0), ValueError, r"soft_update must be in \[0, 1\), got 1"),
    ("max rejections", lambda: LearnerConfig(max_rejections=0), ValueError, r"max_rejections must be >= 1, got 0"),
    ("initial gain length", lambda: scenario(learner=LearnerConfig(initial_gain=(0.1, 0.2, 0.3))), ValueError,
     r"learner.initial_gain must have 1 \+ m = 2 entries .* got 3"),
    # --- exploration ------------------------------------------------------------------------------
    ("exploration kind", lambda: ExplorationConfig(kind="pink"), ValueError, r"kind must be one of .*got 'pink'"),
    ("exploration amplitude", lambda: ExplorationConfig(min_amplitude=0.5, max_amplitude=0.2), ValueError,
     r"max_amplitude must be >= min_amplitude \(0\.5\), got 0\.2"),
    ("exploration sines period", lambda: scenario(exploration=ExplorationConfig(kind="sines", sample_period=0.02)),
     ValueError, r"exploration.sample_period must equal T = 0\.01 s .*got 0\.02"),
    # --- environment ------------------------------------------------------------------------------
    ("Ce zero (constant)", lambda: EnvironmentConfig(kind="constant", Ce_offset=0.0), ValueError,
     r"environment.Ce must be > 0, got 0"),
    ("Ce not positive (sinusoid)", lambda: EnvironmentConfig(Ce_offset=0.1, Ce_amplitude=0.2), ValueError,
     r"environment.Ce_offset - \|environment.Ce_amplitude\| must be > 0 .*Ce_offset=0\.1, Ce_amplitude=0\.2"),
    ("Ce after step", lambda: EnvironmentConfig(kind="step", Ce_after=-0.1), ValueError,
     r"environment.Ce_after must be > 0, got -0\.1"),
    ("Ke zero", lambda: EnvironmentConfig(Ke=0.0), ValueError, r"environment.Ke must be > 0, got 0"),
    ("Ke after step", lambda: EnvironmentConfig(kind="step", Ke_after=0.0), ValueError,
     r"environment.Ke_after must be > 0, got 0"),
    ("step sample", lambda: EnvironmentConfig(kind="step", step_k=-1), ValueError, r"environment.step_k must be >= 0, got -1"),
    ("environment kind", lambda: EnvironmentConfig(kind="ramp"), ValueError,
     r"environment.kind must be one of \['sinusoid', 'constant', 'step', 'alternating'\], got 'ramp'"),
    ("x0 NaN", lambda: EnvironmentConfig(x0=(NAN, 0.0)), ValueError, r"environment.x0 must be finite"),
    ("p_rest shape", lambda: EnvironmentConfig(p_rest=(0.1,)), ValueError,
     r"environment.p_rest must have shape \(2,\), got shape \(1,\)"),
    # --- reachability (nominal arm annulus (0, 0.4) m) ----------------------------------------------
    ("initial reference unreachable", lambda: scenario(environment=EnvironmentConfig(x0=(0.3, 0.3))), ValueError,
     r"environment.x0 \(initial reference\): target p_rest \+ \[0\.3, 0\.3\] .* outside the reachable annulus \(0, 0\.4\) m"),
    ("rest point unreachable", lambda: scenario(environment=EnvironmentConfig(p_rest=(0.45, 0.0))), ValueError,
     r"environment.x0 \(initial reference\).*distance 0\.45 m"),
    ("set point unreachable", lambda: scenario(exosystem=ExosystemConfig(sigma0=((0.3,), (0.3,)))), ValueError,
     r"exosystem set point Ud sigma0: target p_rest \+ \[0\.3, 0\.3\].*outside the reachable annulus"),
    # --- exosystem --------------------------------------------------------------------------------
    ("sigma0 zero", lambda: ExosystemConfig(sigma0=((0.0,), (0.05,))), ValueError, r"exosystem.sigma0 must be nonzero on every axis"),
    ("Wd unstable", lambda: ExosystemConfig(Wd=((1.1,),)), ValueError, r"exosystem.Wd must not be unstable .*1\.1"),
    ("Ud shape", lambda: ExosystemConfig(Ud=((1.0, 0.0),)), ValueError, r"exosystem.Ud must have shape \(1, 1\)"),
    ("axes mismatch", lambda: scenario(exosystem=ExosystemConfig(sigma0=((0.05,),))), ValueError,
     r"exosystem.sigma0 must have one row per environment axis \(2\), got 1"),
    # --- DOB design -------------------------------------------------------------------------------
    ("tau_max zero", lambda: DobConfig(tau_max=0.0), ValueError, r"dob.tau_max must be > 0, got 0"),
    ("tau_max negative", lambda: DobConfig(tau_max=-1.0), ValueError, r"dob.tau_max must be > 0, got -1"),
    ("tau_max NaN", lambda: DobConfig(tau_max=NAN), ValueError, r"dob.tau_max must be finite, got nan"),
    ("tau_max shape", lambda: scenario(dob=DobConfig(tau_max=(5.0, 5.0, 5.0))), ValueError,
     r"dob.tau_max must be a scalar or have one entry per joint \(2\), got shape \(3,\)"),
    ("wbar zero", lambda: DobConfig(wbar=0.0), ValueError, r"dob.wbar must be > 0, got 0"),
    ("dbar negative", lambda: DobConfig(dbar=-0.1), ValueError, r"dob.dbar must be >= 0, got -0\.1"),
    ("margin", lambda: DobConfig(margin=0.9), ValueError, r"dob.margin must be >= 1 .*got 0\.9"),
    ("observer pole", lambda: DobConfig(observer_pole=1.0), ValueError, r"dob.observer_pole must be in \[0, 1\), got 1"),
    ("preset", lambda: DobConfig(preset="book"), ValueError, r"dob.preset must be one of \['arm', 'paper'\], got 'book'"),
    ("solver", lambda: DobConfig(solver="mosek"), ValueError, r"dob.solver must be one of .*got 'mosek'"),
    ("paper preset period", lambda: __import__("diagrams.wiring.full", fromlist=["paper_controller"]).paper_controller(
        scenario(T=0.005, dob=DobConfig(preset="paper"))), ValueError,
     r"dob.preset 'paper' is printed for T = 0\.01 s, got T = 0\.005"),
    # --- external torque, PD, faults ----------------------------------------------------------------
    ("disturbance amplitude", lambda: DisturbanceConfig(amplitude=(-0.1, 0.05)), ValueError,
     r"disturbance.amplitude must be >= 0"),
    ("disturbance shapes", lambda: DisturbanceConfig(offset=(0.0,), amplitude=(0.1, 0.1)), ValueError,
     r"disturbance.offset and disturbance.amplitude must be vectors of one entry per joint, got shapes \(1,\) and \(2,\)"),
    ("disturbance joints", lambda: scenario(disturbance=DisturbanceConfig(offset=(0.0,), amplitude=(0.1,))), ValueError,
     r"disturbance.offset must have one entry per joint \(2\), got 1"),
    ("disturbance frequency", lambda: DisturbanceConfig(frequency_hz=NAN), ValueError, r"disturbance.frequency_hz must be finite"),
    ("Kp zero", lambda: PdConfig(Kp=(0.0, 25.0)), ValueError, r"pd.Kp must be > 0"),
    ("Kd negative", lambda: PdConfig(Kd=(-1.0, 0.9)), ValueError, r"pd.Kd must be >= 0"),
    ("PD joints", lambda: scenario(pd=PdConfig(Kp=(80.0,), Kd=(3.0,))), ValueError,
     r"pd.Kp and pd.Kd must have one entry per joint \(2\)"),
    ("noise negative", lambda: FaultConfig(force_noise_std=-0.1), ValueError, r"faults.force_noise_std must be >= 0, got -0\.1"),
    ("dropout one", lambda: FaultConfig(force_dropout_probability=1.0), ValueError,
     r"faults.force_dropout_probability must be in \[0, 1\), got 1"),
    ("payload negative", lambda: FaultConfig(payload_mass=-0.2, payload_time=1.0), ValueError,
     r"faults.payload_mass must be >= 0, got -0\.2"),
    ("payload time missing", lambda: FaultConfig(payload_mass=0.2), ValueError,
     r"faults.payload_time must be given \(seconds\) when faults.payload_mass > 0"),
    # --- JSON -------------------------------------------------------------------------------------
    ("unknown key", lambda: config_from_dict(ScenarioConfig, {"learner": {"gama": 0.9}}), ValueError,
     r"unknown configuration key 'learner.gama'"),
    ("JSON value checked", lambda: config_from_dict(ScenarioConfig, {"learner": {"gamma": 1.5}}), ValueError,
     r"gamma must be in \(0, 1\), got 1\.5"),
]


@pytest.mark.parametrize("make, error, message", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_refused_with_a_named_message(make, error, message):
    with pytest.raises(error, match=message):
        make()


def test_defaults_and_replacements_are_valid():
    config = ScenarioConfig()
    assert dataclasses.replace(config, duration=1.0).n_steps == 100
    DobConfig(preset="paper")   # a valid preset: constructing it must not raise
