"""What users look at: a picture of a diagram, and an offline 3D animation of a finished run.

:func:`write_diagram_picture` renders ``Diagram.GetGraphvizString()`` to ``stem.svg`` and
``stem.png`` with Graphviz ``dot`` (CI installs it: ``apt-get install graphviz``). Without ``dot``
it still writes ``stem.dot`` (the Graphviz text) and draws a simpler block picture of the same
diagram with matplotlib (one box per system, one arrow per connection, read from the diagram's
``connection_map()``), so ``stem.svg`` / ``stem.png`` always exist; a warning says so.

:func:`record_animation` replays a finished :class:`~diagrams.run.simulate.FullResult` into a Meshcat
bound to localhost, records it, and writes ``meshcat.StaticHtml()``: one self-contained HTML file
(the viewer's JavaScript is inlined; it loads nothing from the network) with play/pause and a time
slider under "Animations" in the control panel.
"""
from __future__ import annotations

import math
import re
import shutil
import subprocess
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.geometry import Box, Meshcat, MeshcatParams, MeshcatVisualizer, MeshcatVisualizerParams, Rgba, Sphere
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder

from systems.arm import add_arm_to_builder, forward_kinematics

__all__ = ["write_diagram_picture", "record_animation", "graphviz_available", "EXTERNAL_SCRIPT"]

# An HTML <script> that loads code from the network; StaticHtml output must contain none.
EXTERNAL_SCRIPT = re.compile(r"<script[^>]+src=[\"']https?:", re.IGNORECASE)


# ----------------------------------------------------------------------------------------------
# diagram picture
# ----------------------------------------------------------------------------------------------
def graphviz_available() -> bool:
    """True when Graphviz ``dot`` is on PATH."""
    return shutil.which("dot") is not None


def _without_loggers(dot: str) -> str:
    """Drake's Graphviz text without the VectorLogSink nodes and their edges (they are one per
    logged signal and crowd the picture). Returns ``dot`` unchanged if its format is not recognised."""
    node = re.compile(r"^(s\d+) \[shape=none.*?^>\];\n", re.DOTALL | re.MULTILINE)
    loggers = {m.group(1) for m in node.finditer(dot) if "<B>VectorLogSink</B>" in m.group(0)}
    if not loggers:
        return dot
    dot = node.sub(lambda m: "" if m.group(1) in loggers else m.group(0), dot)
    edge = re.compile(r"^\s*(s\d+)\S* -> (s\d+)\S*\s*$\n?", re.MULTILINE)
    return edge.sub(lambda m: "" if {m.group(1), m.group(2)} & loggers else m.group(0), dot)


def _system_graph(diagram, include_loggers: bool):
    """Names of the diagram's direct subsystems and the edges (source, target, label) between them."""
    names, edges = {}, []
    for system in diagram.GetSystems():
        if include_loggers or type(system).__name__ != "VectorLogSink":
            names[id(system)] = system.get_name()
    for (dst, in_index), (src, out_index) in diagram.connection_map().items():
        if id(src) in names and id(dst) in names:
            edges.append((id(src), id(dst), src.get_output_port(int(out_index)).get_name()))
    return names, edges


def _layers(nodes: list, edges: list) -> dict:
    """Column of each node: longest path from the sources after dropping the feedback edges
    (the edges a depth-first search from the sources finds pointing back onto its stack)."""
    successors = {key: [] for key in nodes}
    for src, dst, _label in edges:
        if dst not in successors[src]:
            successors[src].append(dst)
    has_input = {dst for _src, dst, _label in edges}
    state, back = {}, set()

    def visit(key):
        state[key] = "open"
        for nxt in successors[key]:
            if state.get(nxt) == "open":
                back.add((key, nxt))
            elif nxt not in state:
                visit(nxt)
        state[key] = "done"

    for key in [k for k in nodes if k not in has_input] + nodes:
        if key not in state:
            visit(key)
    column = {key: 0 for key in nodes}
    for _ in range(len(nodes)):
        changed = False
        for src in nodes:
            for dst in successors[src]:
                if (src, dst) not in back and column[dst] < column[src] + 1:
                    column[dst], changed = column[src] + 1, True
        if not changed:
            break
    return column


def _merged_edges(edges: list) -> dict:
    """One arrow per (source, target) pair, its label the port names joined (no overprinting)."""
    merged: dict = {}
    for src, dst, label in edges:
        merged.setdefault((src, dst), [])
        if label not in merged[(src, dst)]:
            merged[(src, dst)].append(label)
    return {pair: ", ".join(labels) for pair, labels in merged.items()}


def _block_positions(names: dict, edges: list) -> tuple[dict, int, int]:
    """(x, y) of each block: columns by distance from the sources, each column ordered by the
    mean row of the blocks feeding it. Returns the positions, the number of columns and rows."""
    nodes = list(names)
    column = _layers(nodes, edges)
    rows: dict[int, list] = {}
    for key in nodes:
        rows.setdefault(column[key], []).append(key)
    position = {}
    for c in sorted(rows):
        def mean_row(key):
            fed_by = [position[s][1] for s, d, _ in edges if d == key and s in position]
            return -float(np.mean(fed_by)) if fed_by else 0.0
        for r, key in enumerate(sorted(rows[c], key=mean_row)):
            position[key] = (_COLUMN_SPACING * c, -_ROW_SPACING * r)
    return position, max(rows) + 1, max(len(keys) for keys in rows.values())


_COLUMN_SPACING, _ROW_SPACING = 3.2, 1.3   # block grid [data units]: room for labels between columns


def _draw_blocks(diagram, include_loggers: bool, paths: list[Path]) -> None:
    """Fallback picture without Graphviz: systems in columns by their distance from the sources,
    one arrow per connected pair (curved when it feeds back to an earlier column), labelled with
    the output port names on a white background, staggered so that labels do not overprint."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names, edges = _system_graph(diagram, include_loggers)
    position, n_columns, n_rows = _block_positions(names, edges)
    fig, ax = plt.subplots(figsize=(max(7.0, 3.4 * n_columns), max(3.5, 1.4 * n_rows + 1.5)))
    half = 0.9   # half the width of a block's box, where arrows start and end
    for index, ((src, dst), label) in enumerate(sorted(_merged_edges(edges).items(),
                                                       key=lambda item: position[item[0][0]])):
        (x0, y0), (x1, y1) = position[src], position[dst]
        forward = x1 > x0
        start = (x0 + half, y0) if forward else (x0, y0 - 0.3)
        end = (x1 - half, y1) if forward else (x1, y1 - 0.3)
        ax.annotate("", xy=end, xytext=start, zorder=1,
                    arrowprops=dict(arrowstyle="->", color="0.45", lw=0.8,
                                    connectionstyle="arc3,rad=0.0" if forward else "arc3,rad=-0.25"))
        fraction = 0.3 + 0.4 * ((index * 0.618) % 1.0)   # staggered along the arrow
        lx = start[0] + fraction * (end[0] - start[0])
        ly = start[1] + fraction * (end[1] - start[1]) + (0.2 if forward else -0.35 - 0.1 * abs(x1 - x0) / _COLUMN_SPACING)
        ax.text(lx, ly, label, fontsize=7.5, color="0.2", ha="center", va="center", zorder=2,
                bbox=dict(boxstyle="round,pad=0.15", facecolor="white", edgecolor="none", alpha=0.85))
    for key, (x, y) in position.items():
        ax.text(x, y, names[key], ha="center", va="center", fontsize=10, zorder=3,
                bbox=dict(boxstyle="round", facecolor="#dde6f5", edgecolor="#335"))
    ax.set_title(f"{diagram.get_name()}: systems and connections (arrow labels: output ports)\n"
                 "simplified picture; install Graphviz for the one with every port", fontsize=10)
    ax.set_xlim(-1.6, _COLUMN_SPACING * (n_columns - 1) + 1.6)
    ax.set_ylim(-_ROW_SPACING * (n_rows - 1) - 1.2, 0.8)
    ax.axis("off")
    fig.tight_layout()
    for path in paths:
        fig.savefig(path, dpi=120)
    plt.close(fig)


def write_diagram_picture(diagram, out_dir: str | Path, stem: str = "diagram", max_depth: int = 1,
                          include_loggers: bool = False) -> dict[str, Path]:
    """Write a picture of ``diagram`` to ``out_dir``: ``stem.dot`` always, ``stem.svg`` and ``stem.png``.

    Args:
        diagram: a built Drake Diagram.
        max_depth: how many levels of nested diagrams to expand (``GetGraphvizString(max_depth)``).
        include_loggers: draw the VectorLogSink blocks too (default: left out, they only record).

    Returns:
        ``{"dot": path, "svg": path, "png": path}``. With Graphviz ``dot`` on PATH the SVG/PNG are
        its rendering of the Graphviz text; without it they are a simplified matplotlib drawing
        (same blocks and connections, no port tables) and a ``UserWarning`` says so.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    dot_text = diagram.GetGraphvizString(max_depth=int(max_depth))
    if not include_loggers:
        dot_text = _without_loggers(dot_text)
    paths = {"dot": out_dir / f"{stem}.dot", "svg": out_dir / f"{stem}.svg", "png": out_dir / f"{stem}.png"}
    paths["dot"].write_text(dot_text, encoding="utf-8")
    dot = shutil.which("dot")
    if dot is not None:
        for kind in ("svg", "png"):
            subprocess.run([dot, f"-T{kind}", str(paths["dot"]), "-o", str(paths[kind])], check=True,
                           capture_output=True, timeout=120)
    else:
        warnings.warn(f"Graphviz 'dot' not found: wrote {paths['dot']} and a simplified matplotlib picture "
                      f"({paths['svg'].name}, {paths['png'].name}); install graphviz (apt-get install graphviz) "
                      "for the full diagram with ports", UserWarning, stacklevel=2)
        _draw_blocks(diagram, include_loggers, [paths["svg"], paths["png"]])
    return paths


# ----------------------------------------------------------------------------------------------
# animation
# ----------------------------------------------------------------------------------------------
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
        meshcat: an existing ``pydrake.geometry.Meshcat`` to use (e.g. to watch live); default a new
            one bound to localhost on a free port.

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
        meshcat = Meshcat(MeshcatParams(host="localhost", port=None))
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
