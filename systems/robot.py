"""Any serial arm from a URDF / SDF file (or a named preset) as the true and the nominal MultibodyPlant.

:func:`load_robot` reads a :class:`RobotConfig` and returns a :class:`RobotModel`: a fixed-base
arm with a named end-effector frame, one actuator per moving joint (added where the file has none:
URDFs without ``<transmission>`` have none), the joints listed in ``welded_joints`` (e.g. the
gripper fingers) turned into welds, and for the *true* plant the model error of the scenario
(``mass_scale`` / ``inertia_scale`` on ``scaled_links`` and a point ``payload_mass`` [kg] at the
end effector). The nominal plant is the file as written: what the controller believes.

Presets:

- ``two_link`` (default): the paper's planar arm built in code (``systems.arm``; Table 2), the true
  arm with link 2 +20 % mass and inertia, end-effector frame ``"tip"``.
- ``panda``: the Franka Panda of PyPI's ``example-robot-data`` (optional extra
  ``pip install -e ".[robots]"``), fingers welded, end effector ``panda_hand_tcp``, true plant
  +20 % mass and inertia on links 5-7 and a 0.5 kg payload. Offline: the package ships its meshes.

Any other arm: ``preset = "file"`` with ``path`` (a file or a ``package://`` URI), ``end_effector_frame``
and ``q0``; the file's own text decides the rest (``systems.robot_description``: its joints, their
``<limit effort>``, a base it welds to ``world`` itself). Drake's parser warnings about a file are
notes (``systems.notes.parser_notes``).

The model error is applied to the file's text before parsing (``<inertial>`` of the named links),
so the true plant is an ordinary finalized plant with its own default parameters. Drake 1.51
refuses the Panda's ``.stl`` collision meshes when a SceneGraph is attached (``MakeConvexHull only
applies to .obj, .vtk, and .gltf``); plants are built without SceneGraph, and the collision
elements are dropped for the visualised copy (:func:`add_robot_to_builder`).

Units: SI. Shapes: ``q`` (n,), end-effector position (3,) in world.
"""
from __future__ import annotations

import math
import site
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from systems.arm import PlantScratch
from systems.notes import parser_notes
from systems.robot_description import ROBOTS_PACKAGE, RobotLoadError, edited_description, resolve_robot_path
from systems.validation import require_choice, require_finite, require_positive

__all__ = ["RobotConfig", "RobotModel", "RobotLoadError", "load_robot", "example_robot_data_root",
           "add_robot_to_builder", "PRESETS"]

PRESETS = ("two_link", "panda", "file")
PANDA_Q0 = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)   # the "ready" pose: elbow up, hand down
_PANDA_FILE = "robots/panda_description/urdf/panda.urdf"
_ROBOTS_PACKAGE = ROBOTS_PACKAGE


@dataclass(frozen=True)
class RobotConfig:
    """Which robot, and how the simulated (true) robot differs from the controller's model.

    ``None`` fields take the preset's value (see the module docstring). Attributes:
        preset: ``"two_link"``, ``"panda"`` or ``"file"`` (``path`` required).
        path: URDF or SDF file (``preset = "file"``), or a ``package://`` URI of it
            (``package://example-robot-data/robots/...``: the installed package's file); ``package://``
            URIs inside the file resolve against the file's own directory tree and, when installed,
            ``example-robot-data``.
        end_effector_frame: frame name in the model whose origin is the end effector.
        base_link: body welded to the world (default: the model's root body; nothing when the file
            joins its base to a ``<link name="world"/>`` itself).
        welded_joints: joint names turned into welds at their zero position (fingers).
        q0: initial and design configuration [rad], one entry per remaining joint.
        scaled_links: link (body) names whose mass and inertia are scaled in the true plant.
        mass_scale, inertia_scale: factors (> 0) for ``scaled_links``.
        payload_mass: point mass [kg] (>= 0) welded at the end effector of the true plant.
        tau_max: per-joint torque limit [N m] of the feedback (scalar or n); default: the file's
            effort limits (``None`` for ``two_link``: the scenario's ``dob.tau_max``).
        gravity: world gravity [m/s^2] (3,), default -z (``two_link``: its own in-plane -y).
        pd_Kp, pd_Kd: PD baseline gains per joint (default: from the nominal mass matrix at q0, the
            bandwidth lowered until the sampled loop is stable with a gain margin, ``systems.pd_gains``,
            ``diagrams.wiring.robot.robot_pd_gains``); ``two_link`` uses the scenario's ``pd`` section.
        disturbance_offset, disturbance_amplitude: external joint torque d(t) [N m] per joint
            (scalar = every joint); ``two_link`` uses the scenario's ``disturbance`` section.
        lmi_form: DOB certificate, ``"vertex"`` (2^n LMIs), ``"sector"`` (one LMI) or ``"auto"``
            (vertex up to 4 joints, sector above).
    """

    preset: str = "two_link"
    path: str | None = None
    end_effector_frame: str | None = None
    base_link: str | None = None
    welded_joints: tuple[str, ...] | None = None
    q0: tuple | None = None
    scaled_links: tuple[str, ...] | None = None
    mass_scale: float = 1.2
    inertia_scale: float = 1.2
    payload_mass: float | None = None
    tau_max: tuple | float | None = None
    gravity: tuple | None = None
    pd_Kp: tuple | None = None
    pd_Kd: tuple | None = None
    disturbance_offset: tuple | float = 0.05
    disturbance_amplitude: tuple | float = 0.1
    lmi_form: str = "auto"

    def __post_init__(self) -> None:
        require_choice("robot.preset", self.preset, PRESETS)
        require_choice("robot.lmi_form", self.lmi_form, ("auto", "vertex", "sector"))
        if self.preset == "file" and not self.path:
            raise RobotLoadError("robot.path: expected a URDF or SDF file for robot.preset 'file', got none")
        if self.preset != "file" and self.path is not None:
            raise RobotLoadError(f"robot.path: only used with robot.preset 'file', got {self.path!r} "
                                 f"with preset {self.preset!r}")
        require_positive("robot.mass_scale", self.mass_scale)
        require_positive("robot.inertia_scale", self.inertia_scale)
        if self.payload_mass is not None and not (math.isfinite(self.payload_mass) and self.payload_mass >= 0):
            raise RobotLoadError(f"robot.payload_mass: expected a finite mass >= 0 kg, got {self.payload_mass!r}")
        for name in ("welded_joints", "scaled_links"):
            value = getattr(self, name)
            if value is not None:
                if isinstance(value, str) or not all(isinstance(v, str) for v in value):
                    raise RobotLoadError(f"robot.{name}: expected a list of names, got {value!r}")
                object.__setattr__(self, name, tuple(value))
        if self.q0 is not None:
            object.__setattr__(self, "q0", tuple(float(v) for v in require_finite("robot.q0", self.q0)))
        if self.gravity is not None:
            g = require_finite("robot.gravity", self.gravity)
            if g.shape != (3,):
                raise RobotLoadError(f"robot.gravity: expected 3 entries (world x, y, z), got shape {g.shape}")
            object.__setattr__(self, "gravity", tuple(float(v) for v in g))
        if self.tau_max is not None:
            require_positive("robot.tau_max", self.tau_max)
        for name in ("pd_Kp", "pd_Kd"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, tuple(float(v) for v in require_positive(f"robot.{name}",
                                                                                         getattr(self, name))))
        require_finite("robot.disturbance_offset", self.disturbance_offset)
        require_finite("robot.disturbance_amplitude", self.disturbance_amplitude)

    def resolved(self) -> "RobotConfig":
        """A copy with every preset default filled in (``path`` absolute for the Panda)."""
        if self.preset == "two_link":
            return replace(self, end_effector_frame=self.end_effector_frame or "tip",
                           welded_joints=self.welded_joints or (), scaled_links=self.scaled_links or ("link2",),
                           payload_mass=0.0 if self.payload_mass is None else self.payload_mass)
        if self.preset == "panda":
            path = str(example_robot_data_root() / _PANDA_FILE)
            return replace(self, preset="file", path=path,
                           end_effector_frame=self.end_effector_frame or "panda_hand_tcp",
                           base_link=self.base_link or "panda_link0",
                           welded_joints=self.welded_joints if self.welded_joints is not None
                           else ("panda_finger_joint1", "panda_finger_joint2"),
                           q0=self.q0 or PANDA_Q0,
                           scaled_links=self.scaled_links if self.scaled_links is not None
                           else ("panda_link5", "panda_link6", "panda_link7"),
                           payload_mass=0.5 if self.payload_mass is None else self.payload_mass,
                           gravity=self.gravity or (0.0, 0.0, -9.81))
        return replace(self, welded_joints=self.welded_joints or (), scaled_links=self.scaled_links or (),
                       payload_mass=self.payload_mass or 0.0, gravity=self.gravity or (0.0, 0.0, -9.81))


def example_robot_data_root() -> Path:
    """``.../cmeel.prefix/share/example-robot-data`` of the installed PyPI package; a one-line
    :class:`RobotLoadError` saying what to install when it is absent."""
    candidates = list(sys.path) + site.getsitepackages() + [site.getusersitepackages()]
    for entry in candidates:
        root = Path(entry) / "cmeel.prefix" / "share" / _ROBOTS_PACKAGE
        if (root / _PANDA_FILE).is_file():
            return root
    raise RobotLoadError("robot.preset 'panda' needs the example-robot-data package: "
                         "pip install -e \".[robots]\" (or pip install example-robot-data)")


def _root_bodies(plant, instance) -> list:
    """Bodies of ``instance`` that no joint has as its child (before welding)."""
    children = {plant.get_joint(j).child_body().index() for j in plant.GetJointIndices(instance)}
    return [plant.get_body(b) for b in plant.GetBodyIndices(instance) if b not in children]


def _attached_to_world(plant, instance) -> list:
    """Bodies of ``instance`` that the file itself joins to the world (a URDF ``<link name="world">``
    with a fixed joint to the base, as in many ROS descriptions)."""
    world = plant.world_body().index()
    return [plant.get_joint(j).child_body() for j in plant.GetJointIndices(instance)
            if plant.get_joint(j).parent_body().index() == world]


def _weld_base(plant, instance, config: RobotConfig, name: str) -> None:
    """Weld the base to the world: ``robot.base_link``, else the one root body; nothing when the
    file already joins its base to the world. Any body left unattached is a floating base."""
    roots = _root_bodies(plant, instance)
    attached = _attached_to_world(plant, instance)
    if config.base_link is not None:
        if not plant.HasBodyNamed(config.base_link, instance):
            bodies = sorted(plant.get_body(b).name() for b in plant.GetBodyIndices(instance))
            raise RobotLoadError(f"robot.base_link: expected a body of {name} ({', '.join(bodies)}), "
                                 f"got {config.base_link!r}")
        base = plant.GetBodyByName(config.base_link, instance)
    elif len(roots) == 1 and not attached:
        base = roots[0]
    elif roots or not attached:
        raise RobotLoadError(f"robot.base_link: {name} has {len(roots)} root bodies "
                             f"({[b.name() for b in roots]}); name the one to weld to the world")
    else:
        base = attached[0]                       # the file welds its base to the world itself
    if base.index() in {b.index() for b in roots}:
        plant.WeldFrames(plant.world_frame(), base.body_frame())
    loose = [b.name() for b in roots if b.index() != base.index()]
    if loose:
        raise RobotLoadError(f"robot.path: expected a fixed-base arm, got {name} with a floating base "
                             f"(bodies {loose} are not attached to {base.name()!r})")


def _add_from_file(plant, config: RobotConfig, true_plant: bool, drop_collisions: bool):
    """Parse the (edited) file into ``plant``; weld the base; return (instance, efforts)."""
    from pydrake.multibody.parsing import Parser

    robots_root = _robots_root_or_none()
    path = resolve_robot_path(config.path, robots_root)
    scaled = config.scaled_links if true_plant else ()
    text, efforts = edited_description(path, config.welded_joints, scaled, config.mass_scale,
                                       config.inertia_scale, drop_collisions)
    parser = Parser(plant)
    if robots_root is not None:                  # a file that needs no package://example-robot-data
        parser.package_map().Add(_ROBOTS_PACKAGE, str(robots_root))
    extension = "sdf" if path.suffix.lower() == ".sdf" else "urdf"
    with parser_notes(path.name):
        (instance,) = parser.AddModelsFromString(text, extension)
    for joint_index in plant.GetJointIndices(instance):
        joint = plant.get_joint(joint_index)
        if "floating" in joint.type_name() or joint.num_positions() != joint.num_velocities():
            raise RobotLoadError(f"robot.path: expected a fixed-base arm, got {path.name} with a floating base "
                                 f"(joint {joint.name()!r} of type {joint.type_name()})")
    _weld_base(plant, instance, config, path.name)
    return instance, efforts


def _robots_root_or_none() -> Path | None:
    try:
        return example_robot_data_root()
    except RobotLoadError:
        return None


def _add_actuators_and_payload(plant, instance, efforts: dict, ee_frame_name: str, payload_mass: float):
    from pydrake.multibody.tree import SpatialInertia

    for joint_index in plant.GetJointIndices(instance):
        joint = plant.get_joint(joint_index)
        if joint.num_velocities() == 1 and not _has_actuator(plant, joint):
            plant.AddJointActuator(f"{joint.name()}_actuator", joint, math.inf)
    if payload_mass > 0:
        frame = _frame(plant, ee_frame_name)
        payload = plant.AddRigidBody("payload", instance, SpatialInertia.SolidSphereWithMass(payload_mass, 0.02))
        plant.WeldFrames(frame, payload.body_frame())


def _has_actuator(plant, joint) -> bool:
    return any(plant.get_joint_actuator(a).joint().index() == joint.index()
               for a in plant.GetJointActuatorIndices())


def _frame(plant, name: str):
    if not plant.HasFrameNamed(name):
        from pydrake.multibody.tree import FrameIndex

        names = sorted({plant.get_frame(FrameIndex(i)).name() for i in range(plant.num_frames())} - {""})
        raise RobotLoadError(f"robot.end_effector_frame: expected a frame of the model ({names}), got {name!r}")
    return plant.GetFrameByName(name)


def build_robot_plant(config: RobotConfig, true_plant: bool, gravity: bool = True, plant=None,
                      drop_collisions: bool = False, before_finalize=None):
    """A finalized plant (or ``plant``, then finalized) of the resolved ``config``.

    ``true_plant``: with the model error; ``gravity=False``: gravity off (for the linearisation of
    the nominal model, docs/theory.md §6); ``before_finalize(plant)``: called just before
    ``Finalize`` (e.g. to add force elements).
    """
    from pydrake.multibody.plant import MultibodyPlant

    config = config if config.end_effector_frame is not None else config.resolved()
    plant = MultibodyPlant(0.0) if plant is None else plant
    if config.preset == "two_link":
        from systems.arm import add_arm

        params = _two_link_parameters(config, true_plant)
        add_arm(plant, params)
        efforts = {}
        instance = plant.GetModelInstanceByName("arm")
        if not gravity:
            plant.mutable_gravity_field().set_gravity_vector(np.zeros(3))
    else:
        instance, efforts = _add_from_file(plant, config, true_plant, drop_collisions)
        _frame(plant, config.end_effector_frame)
        _add_actuators_and_payload(plant, instance, efforts, config.end_effector_frame,
                                   config.payload_mass if true_plant else 0.0)
        plant.mutable_gravity_field().set_gravity_vector(np.asarray(config.gravity) if gravity else np.zeros(3))
    if before_finalize is not None:
        before_finalize(plant)
    plant.Finalize()
    return plant, efforts


def _two_link_parameters(config: RobotConfig, true_plant: bool):
    from systems.arm import ArmParameters

    params = ArmParameters() if config.q0 is None else ArmParameters(q0=config.q0)
    if config.gravity is not None:
        params = replace(params, gravity=config.gravity)
    if true_plant:
        for name in config.scaled_links:
            if not (name.startswith("link") and name[4:].isdigit() and 1 <= int(name[4:]) <= params.n_joints):
                raise RobotLoadError(f"robot.scaled_links: the two_link arm has links link1..link{params.n_joints}, "
                                     f"got {name!r}")
            params = params.scaled(int(name[4:]) - 1, config.mass_scale, config.inertia_scale)
    return params


@dataclass(eq=False)
class RobotModel:
    """The loaded robot: true and nominal plants (finalized, continuous, no SceneGraph) and its data.

    Attributes:
        config: the resolved :class:`RobotConfig`.
        true_plant: the simulated robot (model error applied).
        nominal_plant: the controller's model (the file as written), with gravity.
        nominal_gravity_free: the same without gravity (linearisation, docs/theory.md §6).
        n: number of actuated joints; q0 (n,) [rad]; tau_limits (n,) [N m] from the file (inf if none).
        tau_limits_source: where ``tau_limits`` come from (``"robot.tau_max"``, the file's
            ``<limit effort>``, or which joints have none: the design takes ``dob.tau_max`` there).
        joint_names: the n joints, in the plants' position order.
    """

    config: RobotConfig
    true_plant: object
    nominal_plant: object
    nominal_gravity_free: object
    q0: np.ndarray
    tau_limits: np.ndarray
    joint_names: tuple
    tau_limits_source: str = "the file's <limit effort>"
    _scratch: dict = field(init=False, repr=False)      # id(plant) -> its scratch context per thread

    def __post_init__(self) -> None:
        self._scratch = {id(plant): PlantScratch(plant)
                         for plant in (self.true_plant, self.nominal_plant, self.nominal_gravity_free)}

    @property
    def n(self) -> int:
        return int(self.nominal_plant.num_positions())

    @property
    def end_effector_frame(self) -> str:
        return self.config.end_effector_frame

    def _context(self, plant, q):
        """This thread's scratch context of ``plant`` (one of the model's plants) at positions ``q``:
        read it before any other call in the thread (:class:`systems.arm.PlantScratch`)."""
        context = self._scratch[id(plant)].context()
        q = np.asarray(q, dtype=float)
        if q.shape != (self.n,):
            raise ValueError(f"q must have shape ({self.n},), got shape {q.shape}")
        plant.SetPositions(context, q)
        return context

    def gravity_torque(self, q, true_plant: bool = False) -> np.ndarray:
        """Nominal ``G_hat(q)`` (n,) [N m] = ``-CalcGravityGeneralizedForces`` (holds the arm); with
        ``true_plant`` the simulated robot's own G(q) (its model error and welded payload included)."""
        plant = self.true_plant if true_plant else self.nominal_plant
        return -np.asarray(plant.CalcGravityGeneralizedForces(self._context(plant, q)), dtype=float)

    def mass_matrix(self, q, true_plant: bool = False) -> np.ndarray:
        plant = self.true_plant if true_plant else self.nominal_plant
        return np.asarray(plant.CalcMassMatrix(self._context(plant, q)), dtype=float)

    def end_effector_pose(self, q):
        """World pose (``RigidTransform``) of the end-effector frame of the nominal plant at ``q``."""
        plant = self.nominal_plant
        context = self._context(plant, q)
        return plant.GetFrameByName(self.end_effector_frame).CalcPoseInWorld(context)


def load_robot(config: RobotConfig | None = None, n_joints: int | None = None) -> RobotModel:
    """Build the true and nominal plants of ``config`` (default: ``two_link``).

    ``n_joints``: the joint count another part of the configuration expects (e.g. gains); a
    mismatch raises :class:`RobotLoadError` naming both.
    """
    config = (RobotConfig() if config is None else config).resolved()
    nominal, efforts = build_robot_plant(config, true_plant=False)
    true, _ = build_robot_plant(config, true_plant=True)
    gravity_free, _ = build_robot_plant(config, true_plant=False, gravity=False)
    n = nominal.num_positions()
    if nominal.num_actuated_dofs() != n or nominal.num_velocities() != n:
        raise RobotLoadError(f"robot.path: expected one actuator per joint, got {n} positions, "
                             f"{nominal.num_velocities()} velocities and {nominal.num_actuated_dofs()} actuators")
    joints = [nominal.get_joint(j) for j in nominal.GetJointIndices() if nominal.get_joint(j).num_positions() == 1]
    joints.sort(key=lambda j: j.position_start())
    names = tuple(j.name() for j in joints)
    if n_joints is not None and int(n_joints) != n:
        raise RobotLoadError(f"robot: the configuration expects {n_joints} joints, the model has {n} ({list(names)})")
    if config.q0 is None:
        q0 = np.asarray(nominal.GetDefaultPositions(), dtype=float)
        if config.preset == "two_link":
            from systems.arm import ArmParameters

            q0 = np.asarray(ArmParameters().q0)
    else:
        q0 = np.asarray(config.q0, dtype=float)
    if q0.shape != (n,):
        raise RobotLoadError(f"robot.q0: expected {n} entries (one per joint {list(names)}), got {q0.size}")
    limits, source = _tau_limits(config, efforts, names)
    return RobotModel(config=config, true_plant=true, nominal_plant=nominal, nominal_gravity_free=gravity_free,
                      q0=q0, tau_limits=limits, joint_names=names, tau_limits_source=source)


def _tau_limits(config: RobotConfig, efforts: dict, names: tuple) -> tuple[np.ndarray, str]:
    """The per-joint torque limits [N m] (``robot.tau_max``, else the file's, inf where it has none)
    and where they come from (:attr:`RobotModel.tau_limits_source`)."""
    n = len(names)
    if config.tau_max is not None:
        tau = np.broadcast_to(np.asarray(config.tau_max, dtype=float), np.shape(config.tau_max) or (n,))
        if tau.shape != (n,):
            raise RobotLoadError(f"robot.tau_max: expected a scalar or {n} entries, got {tau.size}")
        return tau.astype(float).copy(), "robot.tau_max"
    limits = np.array([efforts.get(name, math.inf) for name in names])
    missing = [name for name, limit in zip(names, limits) if not np.isfinite(limit)]
    if not missing:
        return limits, "the file's <limit effort>"
    if len(missing) == n:
        return limits, "dob.tau_max (the model gives no effort limit)"
    return limits, f"the file's <limit effort>, dob.tau_max for {', '.join(missing)} (no limit in the file)"


def add_robot_to_builder(builder, config: RobotConfig, true_plant: bool = True):
    """Plant + SceneGraph in ``builder`` for visualisation (collision geometry dropped: Drake
    refuses the Panda's .stl collision meshes); returns ``(plant, scene_graph)``."""
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph

    config = config.resolved() if config.end_effector_frame is None else config
    if config.preset == "two_link":
        from systems.arm import add_arm_to_builder

        return add_arm_to_builder(builder, _two_link_parameters(config, true_plant), 0.0)
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    build_robot_plant(config, true_plant, plant=plant, drop_collisions=True)
    return plant, scene_graph
