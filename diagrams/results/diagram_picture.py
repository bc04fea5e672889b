"""A picture of a Drake diagram: ``Diagram.GetGraphvizString()`` rendered by Graphviz, or a simpler
matplotlib drawing of the same blocks and connections when Graphviz is not installed.

:func:`write_diagram_picture` renders ``Diagram.GetGraphvizString()`` to ``stem.svg`` and
``stem.png`` with Graphviz ``dot`` (CI installs it: ``apt-get install graphviz``). Without ``dot``
it still writes ``stem.dot`` (the Graphviz text) and draws a simpler block picture of the same
diagram with matplotlib (one box per system, one arrow per connection from its output port to its
input port, routed around the boxes, one label per used output port; read from the diagram's
``connection_map()``), so ``stem.svg`` / ``stem.png`` always exist; a warning says so.
"""
from __future__ import annotations

import re
import shutil
import subprocess
import warnings
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch  # noqa: E402
from matplotlib.path import Path as MplPath  # noqa: E402

__all__ = ["write_diagram_picture", "graphviz_available"]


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


@dataclass(frozen=True)
class _Wire:
    """One connection of the fallback drawing: output port ``out_index`` of block ``src`` to input
    port ``in_index`` of block ``dst`` (keys of :func:`_system_graph`'s names)."""

    src: int
    out_index: int
    dst: int
    in_index: int
    label: str   # the output port's name


def _wires(diagram, names: dict) -> list[_Wire]:
    """The diagram's connections between the drawn blocks, port to port."""
    wires = []
    for (dst, in_index), (src, out_index) in diagram.connection_map().items():
        if id(src) in names and id(dst) in names:
            label = src.get_output_port(int(out_index)).get_name()
            wires.append(_Wire(id(src), int(out_index), id(dst), int(in_index), label))
    return sorted(wires, key=lambda w: (w.src, w.out_index, w.dst, w.in_index))


def _block_positions(names: dict, edges: list) -> tuple[dict, int, int]:
    """(column, row) of each block: columns by distance from the sources, each column ordered by
    the mean row of the blocks feeding it. Returns the grid cells, the number of columns and rows."""
    nodes = list(names)
    column = _layers(nodes, edges)
    rows: dict[int, list] = {}
    for key in nodes:
        rows.setdefault(column[key], []).append(key)
    cell = {}
    for c in sorted(rows):
        def mean_row(key):
            fed_by = [cell[s][1] for s, d, _ in edges if d == key and s in cell]
            return float(np.mean(fed_by)) if fed_by else 0.0
        for r, key in enumerate(sorted(rows[c], key=mean_row)):
            cell[key] = (c, r)
    return cell, max(rows) + 1, max(len(keys) for keys in rows.values())


_ROW_SPACING = 1.8      # least distance of two rows [data units = inches of the figure]
_PORT_SPACING = 0.26    # distance of two ports on a block's edge [data units]
_LABEL_FONT, _NAME_FONT = 7.0, 9.5   # [pt]
#: heading of a fallback drawing when the caller gives no title, and the line under every heading
DEFAULT_TITLE = "systems and connections"
FALLBACK_NOTE = "simplified picture (labels: output ports); install Graphviz for the one with every port"


@dataclass
class _Layout:
    """What the fallback drawing placed (data coordinates): each block's box (x0, y0, x1, y1), each
    port's point, the arrows (one per wire), the port labels (one per used output port)."""

    boxes: dict
    out_ports: dict
    in_ports: dict
    wires: list
    routes: list   # (k, 2) polyline per wire, from its output port to its input port
    arrows: list   # FancyArrowPatch drawn along each route
    labels: list   # matplotlib Text per used output port


def _text_width(ax, text: str, size: float) -> float:
    """Width of ``text`` at ``size`` pt in data units (the axes map one data unit to one inch)."""
    artist = ax.text(0, 0, text, fontsize=size)
    extent = artist.get_window_extent(renderer=ax.figure.canvas.get_renderer())
    artist.remove()
    return extent.width / ax.figure.dpi


def _box_geometry(ax, names: dict, wires: list[_Wire], cell: dict) -> tuple[dict, dict, dict, float]:
    """Boxes sized to their name and their used ports, columns spaced to fit the widest box and the
    longest output label of the column, rows to leave a channel of at least 0.6 between the
    tallest boxes; returns boxes, output- and input-port points and the row spacing."""
    used_out = {key: sorted({w.out_index for w in wires if w.src == key}) for key in names}
    used_in = {key: sorted({w.in_index for w in wires if w.dst == key}) for key in names}
    width = {key: _text_width(ax, names[key], _NAME_FONT) + 0.3 for key in names}
    label = _label_widths(ax, wires, names)
    n_columns = max(c for c, _ in cell.values()) + 1
    col_width = [max(width[k] for k in names if cell[k][0] == c) for c in range(n_columns)]
    col_label = [max(label[k] for k in names if cell[k][0] == c) for c in range(n_columns)]
    x, centre = 0.0, []
    for c in range(n_columns):
        centre.append(x)
        if c + 1 < n_columns:
            x += 0.5 * col_width[c] + col_label[c] + 0.6 + 0.5 * col_width[c + 1]
    ports = {key: max(len(used_out[key]), len(used_in[key]), 1) for key in names}
    row_spacing = max(_ROW_SPACING, _PORT_SPACING * max(ports.values()) + 0.14 + 0.6)
    boxes, out_ports, in_ports = {}, {}, {}
    for key, (c, r) in cell.items():
        half_h = 0.5 * (_PORT_SPACING * ports[key] + 0.14)
        cx, cy = centre[c], -row_spacing * r
        boxes[key] = (cx - 0.5 * width[key], cy - half_h, cx + 0.5 * width[key], cy + half_h)
        for side, used, points in ((boxes[key][2], used_out[key], out_ports), (boxes[key][0], used_in[key], in_ports)):
            for i, port in enumerate(used):
                points[(key, port)] = (side, cy + _PORT_SPACING * (0.5 * (len(used) - 1) - i))
    return boxes, out_ports, in_ports, row_spacing
def _gaps(boxes: dict, cell: dict, labels: dict) -> list[tuple[float, float]]:
    """The free x interval right of each column's boxes and their output labels [data units];
    index -1 (the last entry) is the margin left of column 0."""
    n_columns = max(c for c, _ in cell.values()) + 1
    right = [max(boxes[k][2] + labels[k] for k in boxes if cell[k][0] == c) for c in range(n_columns)]
    left = [min(boxes[k][0] for k in boxes if cell[k][0] == c) for c in range(n_columns)]
    gaps = [(right[c] + 0.05, (left[c + 1] if c + 1 < n_columns else right[c] + 0.6) - 0.05) for c in range(n_columns)]
    return gaps + [(left[0] - 0.6, left[0] - 0.05)]


def _spread(low: float, high: float, index: int, count: int) -> float:
    """The ``index``-th of ``count`` evenly spread values strictly inside (low, high)."""
    return low + (high - low) * (index + 1) / (count + 1)


def _routes(wires: list[_Wire], cell: dict, boxes: dict, points: tuple[dict, dict], labels: dict,
            row_spacing: float) -> list[np.ndarray]:
    """One orthogonal polyline per wire, from its output port (right edge of the source box) to its
    input port (left edge of the target box): right into the free gap after the source column,
    then, unless the target is the next column, along the free channel between two rows to the
    gap before the target column, then into the port. Vertical segments sit in the gaps, beyond
    the labels; horizontal ones in channels: no segment crosses a box. Parallel runs are spread."""
    out_ports, in_ports = points
    gaps = _gaps(boxes, cell, labels)
    by_gap: dict[int, list] = {}
    by_channel: dict[int, list] = {}
    plans = []
    for w in wires:
        (c0, r0), (c1, r1) = cell[w.src], cell[w.dst]
        direct = c1 == c0 + 1
        channel = None if direct else (r1 if r0 <= r1 else r1 + 1)   # channel above row r1 (or below it)
        plans.append((w, c0, c1 - 1, channel))
        by_gap.setdefault(c0, []).append(("d" if direct else "a", w))
        if not direct:
            by_gap.setdefault(c1 - 1, []).append(("b", w))
            by_channel.setdefault(channel, []).append(w)
    for entries in by_gap.values():   # in each gap: jogs that leave, then direct ones, then those that arrive,
        entries.sort(key=lambda entry: "adb".index(entry[0]))   # so no horizontal run overlaps another
    routes = []
    for w, gap_a, gap_b, channel in plans:
        start, end = out_ports[(w.src, w.out_index)], in_ports[(w.dst, w.in_index)]
        first = next(i for i, (_kind, other) in enumerate(by_gap[gap_a]) if other == w)
        xa = _spread(*gaps[gap_a], first, len(by_gap[gap_a]))
        if channel is None:
            routes.append(np.array([start, (xa, start[1]), (xa, end[1]), end]))
            continue
        xb = _spread(*gaps[gap_b], by_gap[gap_b].index(("b", w)), len(by_gap[gap_b]))
        yc = -row_spacing * (channel - 0.5) + _spread(-0.15, 0.15, by_channel[channel].index(w), len(by_channel[channel]))
        routes.append(np.array([start, (xa, start[1]), (xa, yc), (xb, yc), (xb, end[1]), end]))
    return routes


def _block_figure(diagram, include_loggers: bool, title: str = DEFAULT_TITLE):
    """The fallback drawing of :func:`write_diagram_picture` and what it placed (:class:`_Layout`):
    one box per system (its name; as tall as its used ports), one arrow per connection from the
    output port's point on the source's right edge to the input port's point on the target's left
    edge (ports top-down by index), one label per used output port (its name, right of the port,
    above its wire), and the heading ``<diagram name>: <title>``. One data unit is one inch."""
    names, edges = _system_graph(diagram, include_loggers)
    wires = _wires(diagram, names)
    cell, _n_columns, _n_rows = _block_positions(names, edges)
    fig = plt.figure(dpi=120)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    boxes, out_ports, in_ports, row_spacing = _box_geometry(ax, names, wires, cell)
    label_width = _label_widths(ax, wires, names)
    port_label = {(w.src, w.out_index): w.label for w in wires}
    routes = _routes(wires, cell, boxes, (out_ports, in_ports), label_width, row_spacing)
    x0 = min(b[0] for b in boxes.values()) - 0.8
    x1 = max(b[2] for b in boxes.values()) + max(label_width.values()) + 0.8
    y0, y1 = min(b[1] for b in boxes.values()) - 1.0, max(b[3] for b in boxes.values()) + 1.1
    fig.set_size_inches(x1 - x0, y1 - y0)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.axis("off")
    arrows = [ax.add_patch(FancyArrowPatch(path=MplPath(route), arrowstyle="-|>", mutation_scale=8, lw=0.7,
                                           color="0.4", shrinkA=0, shrinkB=0, zorder=1)) for route in routes]
    for key, (bx0, by0, bx1, by1) in boxes.items():
        ax.add_patch(FancyBboxPatch((bx0, by0), bx1 - bx0, by1 - by0, boxstyle="round,pad=0,rounding_size=0.06",
                                    facecolor="#dde6f5", edgecolor="#335", lw=0.9, zorder=3))
        ax.text(0.5 * (bx0 + bx1), 0.5 * (by0 + by1), names[key], ha="center", va="center", fontsize=_NAME_FONT, zorder=4)
    labels = [ax.text(x + 0.04, y + 0.015, port_label[(key, port)], fontsize=_LABEL_FONT, color="0.2",
                      ha="left", va="bottom", zorder=5) for (key, port), (x, y) in sorted(out_ports.items())]
    fig.text(0.5, 1.0 - 0.25 / (y1 - y0), f"{diagram.get_name()}: {title}\n"
             f"{FALLBACK_NOTE}", ha="center", va="top", fontsize=10)
    return fig, _Layout(boxes, out_ports, in_ports, wires, routes, arrows, labels)


def _label_widths(ax, wires: list[_Wire], names: dict) -> dict:
    """Per block, the width [data units] of its longest output-port label plus its offset."""
    return {key: max([_text_width(ax, w.label, _LABEL_FONT) + 0.1 for w in wires if w.src == key] or [0.0])
            for key in names}


def _draw_blocks(diagram, include_loggers: bool, paths: list[Path], title: str) -> None:
    """Fallback picture without Graphviz (:func:`_block_figure`), saved to each of ``paths``."""
    fig, _layout = _block_figure(diagram, include_loggers, title)
    for path in paths:
        fig.savefig(path, dpi=120)
    plt.close(fig)


def write_diagram_picture(diagram, out_dir: str | Path, stem: str = "diagram", max_depth: int = 1,
                          include_loggers: bool = False, title: str = DEFAULT_TITLE) -> dict[str, Path]:
    """Write a picture of ``diagram`` to ``out_dir``: ``stem.dot`` always, ``stem.svg`` and ``stem.png``.

    Args:
        diagram: a built Drake Diagram.
        max_depth: how many levels of nested diagrams to expand (``GetGraphvizString(max_depth)``).
        include_loggers: draw the VectorLogSink blocks too (default: left out, they only record).
        title: what the picture shows, the heading of the matplotlib drawing after the diagram's name
            (Graphviz's rendering is headed by the diagram's name).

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
        _draw_blocks(diagram, include_loggers, [paths["svg"], paths["png"]], title)
    return paths


