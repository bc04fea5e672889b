"""Offline Meshcat animations of a finished run: a Meshcat that does not announce itself, and the
replay of an arm loaded by ``systems.robot`` (the two-link arm's is
``diagrams.results.visualization.record_animation``)."""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat, MeshcatParams, MeshcatVisualizer, MeshcatVisualizerParams, Rgba, Sphere
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder

from diagrams.results.visualization import EXTERNAL_SCRIPT
from systems.robot import RobotModel, add_robot_to_builder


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
    visualizer.StopRecording()
    visualizer.PublishRecording()
    html = meshcat.StaticHtml()
    if EXTERNAL_SCRIPT.search(html):
        raise RuntimeError("meshcat.StaticHtml() references an external script; the animation would need the network")
    out_path = Path(out_path)
    out_path.write_text(html, encoding="utf-8")
    return out_path
