"""Diagram pictures, the offline Meshcat animation, and the custom-diagram example script."""
from __future__ import annotations

import base64
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from matplotlib.transforms import Bbox
from scipy.linalg import solve_discrete_are

from diagrams.results import animation as animation_module
from diagrams.results import diagram_picture, visualization
from diagrams.wiring.cartesian import build_cartesian_diagram
from diagrams.wiring.full import build_full_diagram, design_controller, nominal_model
from diagrams.config import ScenarioConfig
from diagrams.run.simulate import run_cartesian
from diagrams.results.animation import EXTERNAL_SCRIPT, record_animation
from diagrams.results.diagram_picture import write_diagram_picture
from diagrams.results.report import diagram_pictures
from systems.arm import inverse_kinematics_2link

REPO = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")   # on PATH (.ci/run hides it for one run)


@pytest.fixture(scope="module")
def cartesian_diagram():
    return build_cartesian_diagram(ScenarioConfig(duration=1.0))[0]


@pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz dot not installed")
def test_diagram_picture_with_graphviz(cartesian_diagram, tmp_path):
    paths = write_diagram_picture(cartesian_diagram, tmp_path)
    assert set(paths) == {"dot", "svg", "png"}
    assert all(p.stat().st_size > 0 for p in paths.values())
    assert "<svg" in paths["svg"].read_text() and "qlearning_impedance" in paths["svg"].read_text()
    assert paths["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_diagram_picture_without_graphviz(cartesian_diagram, tmp_path, monkeypatch):
    monkeypatch.setattr(diagram_picture.shutil, "which", lambda name: None)
    with pytest.warns(UserWarning, match="Graphviz"):
        paths = write_diagram_picture(cartesian_diagram, tmp_path, stem="plain")
    assert paths["svg"].name == "plain.svg" and "<svg" in paths["svg"].read_text()
    assert paths["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "digraph" in paths["dot"].read_text()


@pytest.fixture(scope="module")
def controller_diagram():
    """The paper's Figure 1 diagram (one DOB loop), the fallback drawing's densest common case."""
    config = ScenarioConfig(duration=1.0)
    model = nominal_model(config)
    design = design_controller(config, model, wbar=1.0, dbar=0.58)
    return build_full_diagram(config, design, model, ("dob",), include_lqr=False)[0]


def _inside(point, box, tol=1e-9):
    return box[0] + tol < point[0] < box[2] - tol and box[1] + tol < point[1] < box[3] - tol


def _crosses(p, q, box) -> bool:
    """An axis-aligned segment p-q passes through the interior of ``box``."""
    (x0, y0), (x1, y1) = p, q
    if abs(y0 - y1) < 1e-12:   # horizontal
        return box[1] < y0 < box[3] and min(x0, x1) < box[2] and max(x0, x1) > box[0]
    return box[0] < x0 < box[2] and min(y0, y1) < box[3] and max(y0, y1) > box[1]


@pytest.mark.parametrize("which", ["cartesian_diagram", "controller_diagram"])
def test_fallback_arrows_reach_their_ports_and_labels_do_not_overlap(which, request):
    diagram = request.getfixturevalue(which)
    fig, layout = diagram_picture._block_figure(diagram, include_loggers=False)
    names, _ = diagram_picture._system_graph(diagram, include_loggers=False)
    connections = [(dst, src) for (dst, _), (src, _) in diagram.connection_map().items()
                   if id(src) in names and id(dst) in names]
    assert len(layout.arrows) == len(layout.routes) == len(layout.wires) == len(connections)   # one per connection
    for wire, vertices, arrow in zip(layout.wires, layout.routes, layout.arrows):
        drawn = arrow.get_path().vertices   # data coordinates (1 unit = 1 inch), with the head
        # the head's tip reaches the port within 1 pt: matplotlib pulls a filled head back by ~half its 0.7 pt line
        assert np.min(np.linalg.norm(drawn - vertices[-1], axis=1)) < 1 / 72
        src, dst = layout.boxes[wire.src], layout.boxes[wire.dst]
        assert vertices[0][0] == pytest.approx(src[2]) and src[1] < vertices[0][1] < src[3]    # leaves the source's edge
        assert vertices[-1][0] == pytest.approx(dst[0]) and dst[1] < vertices[-1][1] < dst[3]  # ends on the target's edge
        for p, q in zip(vertices[:-1], vertices[1:]):
            assert abs(p[0] - q[0]) < 1e-12 or abs(p[1] - q[1]) < 1e-12
            assert not any(_crosses(p, q, box) for box in layout.boxes.values()), (wire.label, p, q)
    boxes = list(layout.boxes.values())
    for i, a in enumerate(boxes):   # no two boxes overlap, with a channel of >= 0.5 in between vertically
        for b in boxes[i + 1:]:
            assert a[2] <= b[0] or b[2] <= a[0] or a[3] + 0.5 <= b[1] or b[3] + 0.5 <= a[1], (a, b)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    extents = [label.get_window_extent(renderer) for label in layout.labels]
    to_display = fig.axes[0].transData.transform
    boxes = [Bbox(to_display([[b[0], b[1]], [b[2], b[3]]])) for b in layout.boxes.values()]
    for i, a in enumerate(extents):
        assert not any(a.overlaps(b) for b in extents[i + 1:]), layout.labels[i].get_text()
        assert not any(a.overlaps(b) for b in boxes), layout.labels[i].get_text()
    assert {label.get_text() for label in layout.labels} == {wire.label for wire in layout.wires}
    if which == "controller_diagram":
        assert "disturbance_torque" in {names[w.src] for w in layout.wires}   # the block of the user's report


def test_the_public_names_stay_importable_from_visualization():
    """``diagrams.results.visualization`` re-exports its names from their homes (one implementation each)."""
    assert visualization.write_diagram_picture is diagram_picture.write_diagram_picture
    assert visualization.graphviz_available is diagram_picture.graphviz_available
    assert visualization.record_animation is animation_module.record_animation
    assert visualization.record_robot_animation is animation_module.record_robot_animation
    assert visualization.EXTERNAL_SCRIPT is animation_module.EXTERNAL_SCRIPT
    assert set(visualization.__all__) <= set(dir(visualization))


def _system_names(diagram) -> set[str]:
    """The names of the diagram's systems but its loggers (named by their address)."""
    return {system.get_name() for system in diagram.GetSystems() if type(system).__name__ != "VectorLogSink"}


def _heading(fig) -> str:
    """The fallback drawing's heading: the figure-level text (the boxes' and labels' texts are the axes')."""
    (text,) = fig.texts
    return text.get_text().splitlines()[0]


def test_each_picture_of_a_run_has_its_own_title_and_says_what_it_holds(controller_diagram):
    """``diagram_controller`` draws the bounded DOB's loop alone (the paper's Figure 1: learner, reference,
    the DOB controller, its plant and disturbance; no LQR twin, no baseline plants) and ``diagram`` what ran;
    the two fallback drawings are headed by different names and titles, each naming what it holds."""
    config = ScenarioConfig(duration=1.0)
    model = nominal_model(config)
    result = SimpleNamespace(config=config, design=design_controller(config, model, wbar=1.0, dbar=0.58), model=model,
                             mode="paper", robot=None, joint=object())
    pictures = diagram_pictures(result)
    assert list(pictures) == ["diagram_controller", "diagram"]
    (alone, alone_title), (ran, ran_title) = pictures["diagram_controller"], pictures["diagram"]
    held = _system_names(alone)
    assert {"controller_dob", "plant_dob", "disturbance_torque", "qlearning_impedance"} <= held
    assert not {name for name in held if name.endswith(("no_dob", "_pd")) or "lqr" in name}, held   # no baselines, no twin
    assert held == _system_names(controller_diagram)    # what the Graphviz path draws for it: the same diagram
    assert {"controller_no_dob", "controller_pd", "plant_no_dob", "plant_pd"} <= _system_names(ran)
    assert "DOB's loop alone" in alone_title and "no twin, no baselines" in alone_title
    assert "LQR twin" in ran_title and "DOB off" in ran_title and "PD" in ran_title
    headings = []
    for diagram, title in pictures.values():
        fig, _layout = diagram_picture._block_figure(diagram, include_loggers=False, title=title)
        headings.append(_heading(fig))
        assert headings[-1] == f"{diagram.get_name()}: {title}"
    assert headings[0] != headings[1] and alone.get_name() != ran.get_name()


def test_no_diagram_picture_without_the_joint_loops():
    """``--part cartesian`` (no joint loops): the Cartesian files alone, no picture to draw."""
    assert diagram_pictures(SimpleNamespace(joint=None)) == {}


def test_loggers_left_out_unless_asked(cartesian_diagram, tmp_path, monkeypatch):
    monkeypatch.setattr(diagram_picture.shutil, "which", lambda name: None)
    with pytest.warns(UserWarning):
        without = write_diagram_picture(cartesian_diagram, tmp_path, stem="a")["dot"].read_text()
        with_loggers = write_diagram_picture(cartesian_diagram, tmp_path, stem="b", include_loggers=True)
    full = with_loggers["dot"].read_text()
    assert "VectorLogSink" in full and "VectorLogSink" not in without
    assert "qlearning_impedance" in without and without.count("->") < full.count("->")


@pytest.fixture(scope="module")
def short_run():
    """A FullResult-like object: a real 2 s Cartesian run; the arm on the IK of the reference
    (what a perfect joint controller would do)."""
    config = ScenarioConfig(duration=2.0)
    cartesian = run_cartesian(config, include_lqr=False)
    p_rest, lengths = np.asarray(config.p_rest), config.arm.lengths
    q, previous = [], config.arm.q0[0]
    for x in cartesian.learned.position:
        q.append(inverse_kinematics_2link(p_rest + x, lengths, elbow_sign=1.0, q1_near=previous))
        previous = q[-1][0]
    return SimpleNamespace(config=config, cartesian=cartesian, loops={"dob": SimpleNamespace(q=np.array(q))})


@pytest.fixture(scope="module")
def animation(short_run, tmp_path_factory):
    return record_animation(short_run, tmp_path_factory.mktemp("anim") / "animation.html")


def _scene_messages(html: str) -> list[bytes]:
    return [base64.b64decode(b) for b in re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)]


def test_animation_is_self_contained_and_recorded(animation):
    html = animation.read_text(encoding="utf-8")
    assert not EXTERNAL_SCRIPT.search(html)
    assert not re.search(r"<script[^>]+src=[\"']https?:", html)
    messages = _scene_messages(html)
    assert any(b"set_object" in m for m in messages)
    recording = [m for m in messages if b"set_animation" in m]
    assert len(recording) == 1
    for path in (b"/drake/arm", b"/reference", b"/force/body", b"/environment/spring"):
        assert path in recording[0], path


def test_animation_rejects_unknown_loop(short_run, tmp_path):
    with pytest.raises(ValueError, match="loop"):
        record_animation(short_run, tmp_path / "a.html", loop="nope")


@pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed")
def test_animation_renders_in_headless_chromium(animation, tmp_path):
    screenshot = tmp_path / "shot.png"
    subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                    "--disable-background-networking", "--disable-component-update", "--disable-sync",
                    f"--user-data-dir={tmp_path / 'profile'}", f"--screenshot={screenshot}", "--window-size=800,600",
                    "--virtual-time-budget=1000", animation.resolve().as_uri()],
                   capture_output=True, timeout=60)
    assert screenshot.exists() and screenshot.stat().st_size > 0
    import matplotlib.image

    pixels = matplotlib.image.imread(screenshot)
    assert pixels.shape[:2] == (600, 800) and pixels[..., :3].std() > 0.01   # not a blank page


def test_custom_diagram_script_runs(tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg")
    done = subprocess.run([sys.executable, str(REPO / "scripts" / "custom_diagram.py"), "--out", str(tmp_path),
                           "--duration", "4"], capture_output=True, text=True, timeout=120, env=env, cwd=REPO)
    assert done.returncode == 0, done.stderr
    assert "final gain" in done.stdout
    assert (tmp_path / "custom_diagram.png").stat().st_size > 0
    assert f"wrote {tmp_path / 'custom_diagram.png'}" in done.stdout   # says where the figure went


def test_custom_diagram_help_shows_the_defaults():
    done = subprocess.run([sys.executable, str(REPO / "scripts" / "custom_diagram.py"), "--help"], capture_output=True,
                          text=True, timeout=60, cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert done.returncode == 0, done.stderr
    help_text = " ".join(done.stdout.split())
    assert "(default: out/custom)" in help_text and "(default: 120)" in help_text


SNIPPET = re.compile(r"<!-- snippet:custom -->\s*```python\n(.*?)```\s*<!-- /snippet -->", re.DOTALL)


def readme_snippet() -> str:
    """The "Build your own diagram" code of README.md, between its markers."""
    match = SNIPPET.search((REPO / "README.md").read_text(encoding="utf-8"))
    if match is None:
        raise AssertionError("no <!-- snippet:custom --> block in README.md")
    return match.group(1)


def _discounted_lqr_gain(Ke: float, Ce: float = 0.11, T: float = 0.01, gamma: float = 0.99, S: float = 1.0,
                         R: float = 0.2, frequency_hz: float = 0.05) -> np.ndarray:
    """Oracle: the DARE gain (SciPy) of eta = [x; sigma], A = blkdiag(1 - T Ke/Ce, Wd), B = [-T/Ce; 0],
    Sbar = S [1, -Ud]'[1, -Ud], discounted by gamma (docs/theory.md §4), written out here."""
    w = 2 * np.pi * frequency_hz * T
    A = np.zeros((3, 3))
    A[0, 0], A[1:, 1:] = 1 - T * Ke / Ce, [[np.cos(w), np.sin(w)], [-np.sin(w), np.cos(w)]]
    B = np.array([[-T / Ce], [0.0], [0.0]])
    C = np.array([[1.0, -1.0, 0.0]])
    P = solve_discrete_are(np.sqrt(gamma) * A, np.sqrt(gamma) * B, S * C.T @ C, np.array([[R]]))
    return np.linalg.solve(R + gamma * B.T @ P @ B, gamma * B.T @ P @ A).ravel()


def test_readme_snippet_runs_and_learns_the_lqr_gain(tmp_path):
    code = readme_snippet()
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(REPO))
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env,
                          cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    match = re.search(r"Lbar = \[([-\d.\se+]+)\]", done.stdout)
    assert match, done.stdout
    learned = np.array([float(v) for v in match.group(1).split()])
    # 20 s after the step to Ke = 1.2 the LSTD-Q gain equals the DARE gain to 1e-4 (measured); 1 %
    # leaves room for the printed rounding (4 decimals) and the exploration's finite-sample error
    np.testing.assert_allclose(learned, _discounted_lqr_gain(Ke=1.2), rtol=0.01, atol=1e-3)
    assert not np.allclose(learned, _discounted_lqr_gain(Ke=0.4), rtol=0.01, atol=1e-3)   # it did adapt
