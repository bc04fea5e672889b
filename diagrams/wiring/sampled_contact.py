"""Contact mode on its sampled model, without an arm: the learned policy and its oracle twin, each on its own
:class:`systems.sampled_contact_medium.SampledContactMedium`, sharing the exosystem and the learner's
exploration (as in ``diagrams/wiring/contact.py``; the tip reaches each reference exactly). The policy of
the learned loop is ``learner.method``'s (``systems.position_learner.learned_position_policy``). Used by the
adaptation study (docs/adaptation_study.md).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from diagrams.config import ScenarioConfig
from diagrams.wiring.cartesian import add_exosystem
from systems.environment import Profile
from systems.position_learner import OraclePositionPolicy, learned_position_policy
from systems.sampled_contact_medium import SampledContactMedium


@dataclass
class SampledContactLoop:
    """Handles of one loop: its policy, its medium and loggers (period T)."""

    name: str
    policy: object
    medium: SampledContactMedium
    position_log: VectorLogSink        # x(k)
    force_log: VectorLogSink           # at kT: f(k-1), the force of the previous sample
    gain_log: VectorLogSink            # K(k)
    exploration_log: VectorLogSink     # e(k)
    parameters_log: VectorLogSink      # Ce(k)..., Ke(k)...


@dataclass
class SampledContactHandles:
    sigma_log: VectorLogSink
    loops: dict[str, SampledContactLoop] = field(default_factory=dict)


def build_sampled_contact_diagram(config: ScenarioConfig, profile: Profile | None = None
                                  ) -> tuple[Diagram, SampledContactHandles]:
    """The learned loop and its oracle twin on the sampled model of ``profile`` (default
    ``config.environment.profile()``), one axis per row of ``config.exosystem.sigma0``."""
    profile = config.environment.profile() if profile is None else profile
    contact, learner, T, x0 = config.contact, config.learner, config.T, config.environment.x0
    builder = DiagramBuilder()
    exosystem, sigma_log = add_exosystem(builder, config)
    handles = SampledContactHandles(sigma_log)
    for name in ("learned", "oracle"):
        medium = builder.AddNamedSystem(f"medium_{name}", SampledContactMedium(profile, T, x0))
        if name == "learned":
            block = learned_position_policy(config.exosystem, contact, T, learner, x0)
        else:
            block = OraclePositionPolicy(config.exosystem, contact, T, learner.gamma, learner.S, learner.R, x0)
        policy = builder.AddNamedSystem(f"policy_{name}", block)
        builder.Connect(medium.GetOutputPort("position"), policy.GetInputPort("position"))
        builder.Connect(exosystem.GetOutputPort("sigma"), policy.GetInputPort("sigma"))
        builder.Connect(policy.GetOutputPort("next_reference"), medium.GetInputPort("next_reference"))
        if name == "learned":
            builder.Connect(medium.GetOutputPort("average_force"), policy.GetInputPort("measured_force"))
        else:
            builder.Connect(medium.GetOutputPort("parameters"), policy.GetInputPort("parameters"))

        def log(port):
            return LogVectorOutput(port, builder, T)

        handles.loops[name] = SampledContactLoop(
            name, policy, medium, log(medium.GetOutputPort("position")), log(medium.GetOutputPort("average_force")),
            log(policy.GetOutputPort("gain")), log(policy.GetOutputPort("exploration")),
            log(medium.GetOutputPort("parameters")))
    builder.Connect(handles.loops["learned"].policy.GetOutputPort("exploration"),
                    handles.loops["oracle"].policy.GetInputPort("exploration"))
    diagram = builder.Build()
    diagram.set_name("contact_on_the_sampled_model")
    return diagram, handles


__all__ = ["SampledContactHandles", "SampledContactLoop", "build_sampled_contact_diagram"]
