"""One entry for the diagram of any robot x mode: :func:`build_scenario_diagram`.

The robot supplies the plants, kinematics, nominal model and limits (the two-link arm of
``systems.arm`` or an arm loaded by ``systems.robot``, n joints); the mode supplies the Cartesian
side (environment, learner, oracle or LQR twin, the reference the joint loops follow):

========== ================================================ ==============================================
robot      ``mode = "paper"`` (the paper's cascade)          ``mode = "contact"`` (the arm touches the medium)
========== ================================================ ==============================================
two_link   :func:`diagrams.wiring.full.build_full_diagram`     :func:`diagrams.wiring.contact.build_contact_diagram`
urdf       :func:`diagrams.wiring.robot.build_robot_diagram`   :func:`diagrams.wiring.robot_contact.build_robot_contact_diagram`
========== ================================================ ==============================================

Every builder takes ``(config, design, model, controllers, include_twin, robot)``: ``controllers`` a
subset of :data:`diagrams.wiring.full.CONTROLLERS` (contact mode: ``("pd",)`` runs the PD controller on
the learned loop, anything else the DOB), ``include_twin`` the LQR twin (paper) or the oracle twin
(contact); ``None``: the mode's default (paper: with the twin; contact: ``contact.include_oracle``), ``robot`` the loaded
``systems.robot.RobotModel`` (``None`` for the two-link arm).
"""
from __future__ import annotations

from typing import Callable

from pydrake.systems.framework import Diagram

from diagrams.wiring.contact import build_contact_diagram
from diagrams.wiring.full import CONTROLLERS, build_full_diagram
from diagrams.wiring.robot import build_robot_diagram, pd_gains
from diagrams.wiring.robot_contact import build_robot_contact_diagram
from diagrams.config import ScenarioConfig
from systems.dob import PdGravityController
from systems.robot import RobotModel

MODES = ("paper", "contact")
ROBOT_KINDS = ("two_link", "urdf")


def robot_kind(config: ScenarioConfig) -> str:
    """``"two_link"`` (the closed-form planar arm of ``systems.arm``) or ``"urdf"`` (``robot.preset``
    ``"panda"`` or ``"file"``: an n-joint arm of ``systems.robot.load_robot``)."""
    return "two_link" if config.robot.preset == "two_link" else "urdf"


def contact_controller(controllers) -> str:
    """The contact builders' controller of the learned loop: ``"pd"`` for ``("pd",)``, else ``"dob"``."""
    return "pd" if tuple(controllers or ()) == ("pd",) else "dob"


def _default_twin(include_twin: bool | None) -> bool:
    """The cascade's LQR twin: on unless ``include_twin`` is False."""
    return include_twin is None or bool(include_twin)


def _two_link_paper(config, design, model, controllers, include_twin, robot):
    return build_full_diagram(config, design, model, tuple(controllers), include_lqr=_default_twin(include_twin))


def _two_link_contact(config, design, model, controllers, include_twin, robot):
    return build_contact_diagram(config, config.contact, design, model, contact_controller(controllers),
                                 include_oracle=include_twin)


def _urdf_paper(config, design, model, controllers, include_twin, robot):
    return build_robot_diagram(config, robot, design, model, tuple(controllers),
                               include_lqr=_default_twin(include_twin))


def _pd_factory(config: ScenarioConfig, robot: RobotModel, model) -> Callable[[], PdGravityController]:
    """A new PD + nominal gravity block per call, with the robot's :func:`diagrams.wiring.robot.pd_gains`."""
    Kp, Kd = pd_gains(robot, model)
    return lambda: PdGravityController(model.gravity_torque, config.T, Kp, Kd)


def _urdf_contact(config, design, model, controllers, include_twin, robot):
    """Contact mode on an n-joint URDF arm: :func:`diagrams.wiring.robot_contact.build_robot_contact_diagram`
    (n-axis Kelvin-Voigt medium at ``contact.frame``, the force source of ``contact.force_source``, each
    joint loop wired by :func:`diagrams.wiring.full.wire_joint_loop`); ``("pd",)``: PD + nominal gravity
    with the robot's :func:`diagrams.wiring.robot.pd_gains` on every loop, else the DOB of ``design``."""
    factory = _pd_factory(config, robot, model) if contact_controller(controllers) == "pd" else None
    return build_robot_contact_diagram(config, robot, design, model, include_oracle=include_twin,
                                       controller_factory=factory)


#: (robot kind, mode) -> the builder of that scenario's diagram
BUILDERS: dict[tuple[str, str], Callable] = {
    ("two_link", "paper"): _two_link_paper, ("two_link", "contact"): _two_link_contact,
    ("urdf", "paper"): _urdf_paper, ("urdf", "contact"): _urdf_contact}


def check_mode(mode: str) -> None:
    """Raise ``ValueError`` naming ``mode`` unless it is one of :data:`MODES`."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")


def build_scenario_diagram(config: ScenarioConfig, design, model, controllers: tuple[str, ...] = CONTROLLERS,
                           mode: str = "paper", include_twin: bool | None = None, robot: RobotModel | None = None
                           ) -> tuple[Diagram, object]:
    """The diagram of ``config``'s robot in ``mode`` with the DOB gains of ``design`` (``None`` for a
    PD-only run) and the controllers' nominal ``model``; returns ``(diagram, handles)`` (the handles
    of the builder in :data:`BUILDERS`). ``robot``: the loaded arm, required for a URDF robot."""
    check_mode(mode)
    kind = robot_kind(config)
    if kind == "urdf" and robot is None:
        raise ValueError(f"robot: a {config.robot.preset!r} scenario needs its loaded RobotModel, got None")
    return BUILDERS[(kind, mode)](config, design, model, controllers, include_twin, robot)
