"""Offline Meshcat animations of a finished run: a Meshcat that does not announce itself, the replay
of the two-link arm (:func:`record_animation`) and of an arm loaded by ``systems.robot``
(:func:`record_robot_animation`).

Each replays a finished run into a Meshcat bound to localhost, records it, and writes
``meshcat.StaticHtml()``: one self-contained HTML file (the viewer's JavaScript is inlined; it loads
nothing from the network, :data:`EXTERNAL_SCRIPT` refuses one that would) with play/pause and a time
slider under "Animations" in the control panel.
"""
from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.geometry import Box, Meshcat, MeshcatParams, MeshcatVisualizer, MeshcatVisualizerParams, Rgba, Sphere
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder

from systems.arm import add_arm_to_builder, forward_kinematics
from systems.robot import RobotModel, add_robot_to_builder

__all__ = ["record_animation", "record_robot_animation", "new_meshcat", "EXTERNAL_SCRIPT"]

# An HTML <script> that loads code from the network; StaticHtml output must contain none.
EXTERNAL_SCRIPT = re.compile(r"<script[^>]+src=[\"']https?:", re.IGNORECASE)


def new_meshcat() -> Meshcat:
    """A localhost Meshcat on a free port, created with Drake's logger held at WARNING (no
    ``INFO:drake:Meshcat listening ...`` line: the recording is written offline, nobody connects)."""
    logger = logging.getLogger("drake")
    level = logger.level
    logger.setLevel(logging.WARNING)
    try:
        return Meshcat(MeshcatParams(host="localhost", port=None))
    finally:
        logger.setLevel(level)


def record_robot_animation(full, robot: RobotModel, out_path, fps: float = 15.0, speed: float = 4.0,
                           loop: str = "dob", meshcat=None) -> Path:
    """Replay the run of ``loop`` in a localhost Meshcat (the true robot with its visual meshes, no
    collision geometry; a green sphere at the Cartesian reference p_rest + x(k)) and write the
    self-contained ``StaticHtml`` to ``out_path``; ``speed`` x real time. ``full``: a
    :class:`diagrams.results.metrics.FullResult` or an object with its ``config.T``, ``loops[loop].q``
    and ``cartesian.learned.position``; ``meshcat``: one to use (default :func:`new_meshcat`)."""

    q = np.asarray(full.loops[loop].q, dtype=float)
    x = np.asarray(full.cartesian.learned.position, dtype=float)
    p_rest = robot.end_effector_pose(robot.q0).translation()
    meshcat = new_meshcat() if meshcat is None else meshcat
    builder = DiagramBuilder()
    plant, scene_graph = add_robot_to_builder(builder, robot.config, true_plant=True)
    visualizer = MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat,
                                                MeshcatVisualizerParams(publish_period=1.0 / fps, prefix="robot"))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    meshcat.SetObject("/reference", Sphere(0.015), Rgba(0.1, 0.8, 0.2, 0.7))
    meshcat.SetCameraPose(p_rest + np.array([1.0, -1.0, 0.3]), 0.5 * p_rest)
    T, n = float(full.config.T), min(len(q), len(x))
    visualizer.StartRecording(set_transforms_while_recording=True)
    for j in range(int((n - 1) * T / speed * fps) + 1):
        t = j / fps
        k = min(int(round(t * speed / T)), n - 1)
        context.SetTime(t)
        plant.SetPositions(plant_context, q[k])
        visualizer.ForcedPublish(visualizer.GetMyContextFromRoot(context))
        meshcat.SetTransform("/reference", RigidTransform(p_rest + x[k]), t)
    return _write_static_html(meshcat, visualizer, out_path)


def _rotation_z_to(direction: np.ndarray):
    """A rotation taking +z to the unit vector ``direction``."""
    from pydrake.math import RotationMatrix

    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, direction)
    s, c = np.linalg.norm(axis), float(np.dot(z, direction))
    if s < 1e-12:
        return RotationMatrix() if c > 0 else RotationMatrix.MakeXRotation(math.pi)
    from pydrake.common.eigen_geometry import AngleAxis

    return RotationMatrix(AngleAxis(math.atan2(s, c), axis / s))


class _Segment:
    """A cylinder from a to b, animated: the rigid pose on ``path``, the length as the ``scale`` of
    ``path/body`` (a unit-length cylinder), the arrow head (optional) a cone at b."""

    def __init__(self, meshcat, path: str, radius: float, rgba, head: float = 0.0):
        from pydrake.geometry import Cylinder, MeshcatCone

        self.meshcat, self.path, self.head = meshcat, path, head
        meshcat.SetObject(f"{path}/body", Cylinder(radius, 1.0), rgba)
        if head > 0:
            meshcat.SetObject(f"{path}/head/cone", MeshcatCone(head, 0.6 * head, 0.6 * head), rgba)

    def set(self, a: np.ndarray, b: np.ndarray, t: float) -> None:
        from pydrake.math import RigidTransform, RotationMatrix

        d = np.asarray(b, float) - np.asarray(a, float)
        length = float(np.linalg.norm(d))
        direction = d / length if length > 1e-12 else np.array([1.0, 0.0, 0.0])
        R = _rotation_z_to(direction)
        shaft = max(length - self.head, 1e-6) if self.head > 0 else max(length, 1e-6)
        self.meshcat.SetTransform(self.path, RigidTransform(R, np.asarray(a, float)), t)
        self.meshcat.SetTransform(f"{self.path}/body", RigidTransform([0.0, 0.0, 0.5 * shaft]), t)
        self.meshcat.SetProperty(f"{self.path}/body", "scale", [1.0, 1.0, shaft], t)
        if self.head > 0:
            # MeshcatCone: apex at its origin, opening along +z; turn it so the apex sits at b.
            self.meshcat.SetTransform(f"{self.path}/head",
                                      RigidTransform(RotationMatrix.MakeXRotation(math.pi), [0, 0, length]), t)
            self.meshcat.SetProperty(f"{self.path}/head", "visible", length > 0.5 * self.head, t)


def _as_xyz(p2: np.ndarray, z: float = 0.0) -> np.ndarray:
    return np.array([float(p2[0]), float(p2[1]), z])


def record_animation(result, out_path: str | Path, fps: float = 30.0, loop: str = "dob",
                     force_scale: float | None = None, meshcat=None, speed: float = 1.0) -> Path:
    """Replay a finished run in a localhost Meshcat, record it, write a self-contained HTML file.

    The scene (the arm moves in the world x-y plane, seen from +z, gravity down the screen):

    - the simulated arm of loop ``loop`` (``result.loops[loop].q``), drawn by a MeshcatVisualizer
      from the plant of :func:`systems.arm.add_arm_to_builder` with the true arm ``config.arm``;
    - the environment: a translucent plate centred on its rest point ``config.p_rest`` (dark
      sphere), and a grey spring from the rest point to the environment's position p_rest + x(k);
    - the reference tip position p_rest + x(k) (green sphere: what the joint controller tracks)
      and the desired position p_rest + xd(k) of the exosystem (small white sphere);
    - the interaction force fe(k) as a red arrow from the arm's tip, ``force_scale`` m per N
      (default: the largest |fe| of the run draws 0.1 m).

    Args:
        result: a :class:`diagrams.run.simulate.FullResult` (or an object with the same fields:
            ``config`` (T, arm, p_rest), ``loops[loop].q``, ``cartesian.learned.position`` /
            ``.force``, optionally ``cartesian.sigma``).
        out_path: the HTML file to write (parents created).
        fps: frames per second of the recording (samples of the run are picked, not interpolated).
        speed: playback speed (2.0 plays the run twice as fast).
        meshcat: an existing ``pydrake.geometry.Meshcat`` to use (e.g. to watch live); default
            :func:`new_meshcat` (localhost, a free port).

    Returns:
        ``out_path``. Raises RuntimeError if the HTML would load a script from the network.
    """
    if not fps > 0 or not speed > 0:
        raise ValueError(f"fps and speed must be > 0, got fps={fps}, speed={speed}")
    config = result.config
    if loop not in result.loops:
        raise ValueError(f"loop must be one of {sorted(result.loops)}, got {loop!r}")
    q = np.asarray(result.loops[loop].q, float)
    x = np.asarray(result.cartesian.learned.position, float)
    fe = np.asarray(result.cartesian.learned.force, float)
    n = min(len(q), len(x), len(fe))
    xd = None
    sigma = getattr(result.cartesian, "sigma", None)
    if sigma is not None:
        xd = np.asarray(sigma, float)[:n] @ config.exosystem.Ud_matrix[0]
    reach = float(sum(config.arm.lengths))
    if force_scale is None:
        peak = float(np.max(np.linalg.norm(fe[:n], axis=1))) if n else 0.0
        force_scale = 0.25 * reach / peak if peak > 0 else 1.0

    meshcat, plant, plant_context, context, visualizer, markers = _arm_scene(config, fps, meshcat, xd is not None)
    _record_frames(meshcat, plant, plant_context, context, visualizer, markers,
                   _Replay(q[:n], x[:n], fe[:n], None if xd is None else xd[:n]), config, fps, speed, force_scale)
    return _write_static_html(meshcat, visualizer, out_path)


def _arm_scene(config, fps: float, meshcat, with_desired: bool):
    """The Meshcat scene of :func:`record_animation`: the arm's plant with a visualiser, the
    environment plate, rest point and spring, the reference and desired markers, the force arrow."""
    reach = float(sum(config.arm.lengths))
    p_rest = np.asarray(config.p_rest, float)
    if meshcat is None:
        meshcat = new_meshcat()
    meshcat.Delete()
    meshcat.DeleteRecording()
    meshcat.SetProperty("/Grid", "visible", False)
    meshcat.SetProperty("/Axes", "visible", False)

    builder = DiagramBuilder()
    plant, scene_graph = add_arm_to_builder(builder, config.arm)
    visualizer = MeshcatVisualizer.AddToBuilder(
        builder, scene_graph, meshcat, MeshcatVisualizerParams(publish_period=1.0 / fps, prefix="arm"))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)

    # Static scene (behind the arm, z < 0) and the animated markers.
    z_back = -0.03
    plate = 0.35 * reach
    meshcat.SetObject("/environment/plate", Box(plate, plate, 0.002), Rgba(0.55, 0.75, 0.55, 0.35))
    meshcat.SetTransform("/environment/plate", RigidTransform(_as_xyz(p_rest, z_back)))
    meshcat.SetObject("/environment/rest_point", Sphere(0.02 * reach), Rgba(0.15, 0.15, 0.15, 1.0))
    meshcat.SetTransform("/environment/rest_point", RigidTransform(_as_xyz(p_rest, z_back)))
    spring = _Segment(meshcat, "/environment/spring", 0.004 * reach, Rgba(0.5, 0.5, 0.5, 1.0))
    meshcat.SetObject("/reference", Sphere(0.03 * reach), Rgba(0.1, 0.8, 0.2, 0.6))
    if with_desired:
        meshcat.SetObject("/desired", Sphere(0.015 * reach), Rgba(1.0, 1.0, 1.0, 0.9))
    force = _Segment(meshcat, "/force", 0.006 * reach, Rgba(0.9, 0.1, 0.1, 1.0), head=0.04 * reach)
    centre = 0.5 * (np.zeros(2) + p_rest)
    meshcat.SetCameraPose(np.array([centre[0], centre[1] - 0.02, 1.0 * reach]), _as_xyz(centre))

    return meshcat, plant, plant_context, context, visualizer, (spring, force)


@dataclass(frozen=True)
class _Replay:
    """The samples an animation shows: q (N, n) [rad], x, fe (N, 2) [m, N], xd (N, 2) [m] or None."""

    q: np.ndarray
    x: np.ndarray
    fe: np.ndarray
    xd: np.ndarray | None


def _record_frames(meshcat, plant, plant_context, context, visualizer, markers, replay: _Replay, config,
                   fps: float, speed: float, force_scale: float) -> None:
    """One recorded frame per 1/fps s of playback (``speed`` x simulated time), samples picked."""
    spring, force = markers
    q, x, fe, xd = replay.q, replay.x, replay.fe, replay.xd
    n = len(q)
    p_rest = np.asarray(config.p_rest, float)
    lengths = config.arm.lengths
    z_back = -0.03
    T = float(config.T)
    duration = (n - 1) * T
    n_frames = int(math.floor(duration / speed * fps + 1e-9)) + 1
    visualizer.StartRecording(set_transforms_while_recording=True)
    for j in range(n_frames):
        t = j / fps                      # playback time
        k = min(int(round(t * speed / T)), n - 1)
        context.SetTime(t)
        plant.SetPositions(plant_context, q[k])
        visualizer.ForcedPublish(visualizer.GetMyContextFromRoot(context))
        reference = _as_xyz(p_rest + x[k])
        tip = _as_xyz(forward_kinematics(q[k], lengths), 0.01)
        meshcat.SetTransform("/reference", RigidTransform(reference), t)
        spring.set(_as_xyz(p_rest, z_back), reference + [0, 0, z_back], t)
        if xd is not None:
            meshcat.SetTransform("/desired", RigidTransform(_as_xyz(p_rest + xd[k], 0.005)), t)
        force.set(tip, tip + force_scale * _as_xyz(fe[k]), t)


def _write_static_html(meshcat, visualizer, out_path) -> Path:
    """Publish the recording and write Meshcat's self-contained HTML (refused if it needs the network)."""
    visualizer.StopRecording()
    visualizer.PublishRecording()
    html = meshcat.StaticHtml()
    if EXTERNAL_SCRIPT.search(html):
        raise RuntimeError("meshcat.StaticHtml() references an external script; the animation would need "
                           "the network to play")
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(html, encoding="utf-8")
    return out_path
