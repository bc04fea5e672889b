"""Figure properties a reader relies on, checked on the returned matplotlib Figures.

The figures are drawn from synthetic results (arrays of known shape; the plotting code reads only
these fields), for 2 and 7 joints, with and without the LQR twin. Checked (docs/decisions.md item 21):
one legend per figure, a unit in brackets on every y axis and on t, the reference drawn thinner
and dashed above the learned curve, the DOB's bound on each of the DOB's joint-error panels and on no
other controller's, per-joint panels scaled to the errors, no log axis with a tick at 0, and no legend
entry without a line.
"""
from __future__ import annotations

import re
from types import SimpleNamespace

import numpy as np
import pytest
from matplotlib.lines import Line2D

from diagrams.config import ScenarioConfig
from diagrams.results import contact_figures, figures
from diagrams.results.metrics import CartesianResult, LoopLog

N_SAMPLES, T = 400, 0.01
UNIT = re.compile(r"\[[^\]]+\]")


def _loop(rng, n_axes: int, eta: int, offset: float) -> LoopLog:
    gain = 0.5 + offset + 0.01 * rng.standard_normal((N_SAMPLES, n_axes, eta))
    cost = np.abs(rng.standard_normal((N_SAMPLES, n_axes))) * 1e-2
    cost[0] = 0.0   # the learner's first estimate: exactly 0, which a log axis cannot draw
    return LoopLog(position=0.01 * rng.standard_normal((N_SAMPLES, n_axes)),
                   force=0.01 * rng.standard_normal((N_SAMPLES, n_axes)), gain=gain, cost_to_go=cost,
                   Ce=np.full((N_SAMPLES, n_axes), 0.11), Ke=np.full((N_SAMPLES, n_axes), 0.4))


def cartesian_result(lqr: bool = True, n_axes: int = 2) -> CartesianResult:
    rng = np.random.default_rng(0)
    config = ScenarioConfig(duration=N_SAMPLES * T)
    m = config.exosystem.m
    return CartesianResult(config=config, t=T * np.arange(N_SAMPLES), sigma=np.ones((N_SAMPLES, n_axes, m)) * 0.05,
                           learned=_loop(rng, n_axes, 1 + m, 0.0), lqr=_loop(rng, n_axes, 1 + m, 0.001) if lqr else None,
                           wall_s=0.0)


def full_result(n: int, bound: float | None = 0.003):
    rng = np.random.default_rng(1)
    cart = cartesian_result()
    reference = np.hstack([np.sin(np.linspace(0, 3, N_SAMPLES))[:, None] * np.ones(n), np.zeros((N_SAMPLES, n))])
    loops = {name: SimpleNamespace(q=reference[:, :n] + scale * rng.standard_normal((N_SAMPLES, n)))
             for name, scale in (("dob", 1e-4), ("no_dob", 1e-3), ("pd", 1e-2))}
    return SimpleNamespace(cartesian=cart, reference=reference, loops=loops, design=SimpleNamespace(bound=bound),
                           metrics={"certified": True}, config=cart.config)


def contact_result():
    rng = np.random.default_rng(2)
    config = ScenarioConfig(duration=N_SAMPLES * T)
    m = config.exosystem.m
    def loop():
        fe = 0.02 * rng.standard_normal((N_SAMPLES, 2))
        x = 0.05 + 1e-3 * rng.standard_normal((N_SAMPLES, 2))
        return SimpleNamespace(gain=0.9 + 1e-3 * rng.standard_normal((N_SAMPLES, 2, 1 + m)), fe=fe,
                               fe_measured=fe.copy(), x=x, xr=x + 1e-4)
    return SimpleNamespace(t=T * np.arange(N_SAMPLES), config=config, loops={"learned": loop(), "oracle": loop()},
                           oracle_gain=np.full((N_SAMPLES, 2, 1 + m), 0.9), sigma=np.full((N_SAMPLES, 2, m), 0.05))


def all_figures(tmp_path):
    """(name, Figure) of every figure function on the synthetic results."""
    cart, out = cartesian_result(), tmp_path
    made = [("fig3", figures.fig3_impedance_gain(cart, out / "3.png")),
            ("fig3_no_lqr", figures.fig3_impedance_gain(cartesian_result(lqr=False), out / "3b.png")),
            ("fig4", figures.fig4_interaction_force(cart, out / "4.png")),
            ("fig5", figures.fig5_cost_to_go(cart, out / "5.png")),
            ("gain_error", figures.gain_error_figure(cart, out / "g.png"))]
    for n in (2, 7):
        made += [(f"fig6_n{n}", figures.fig6_joint_positions(full_result(n), out / f"6_{n}.png")),
                 (f"fig7_n{n}", figures.fig7_joint_errors(full_result(n), out / f"7_{n}.png"))]
    made += [("contact_policy", contact_figures.fig_contact_policy(contact_result(), out / "cp.png")),
             ("contact_force", contact_figures.fig_contact_force(contact_result(), out / "cf.png"))]
    return made


@pytest.fixture(scope="module")
def figure_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("figures")


@pytest.fixture(scope="module")
def made(figure_dir):
    return all_figures(figure_dir)


def _panels(fig):
    return [ax for ax in fig.get_axes() if ax.has_data()]


def test_every_function_returns_its_figure_and_writes_the_png(made, figure_dir):
    assert len(made) == 11
    for name, fig in made:
        assert hasattr(fig, "get_axes") and _panels(fig), name
    pngs = sorted(figure_dir.glob("*.png"))
    assert len(pngs) == 11 and all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)


def test_one_legend_per_figure(made):
    for name, fig in made:
        assert len(fig.legends) == 1, name
        assert all(ax.get_legend() is None for ax in fig.get_axes()), name


def test_every_axis_has_a_unit_in_brackets(made):
    for name, fig in made:
        for ax in _panels(fig):
            assert UNIT.search(ax.get_ylabel()), (name, ax.get_ylabel())
        bottom = [ax for ax in _panels(fig) if ax.get_xlabel()]
        assert bottom and all(ax.get_xlabel() == "t [s]" for ax in bottom), name


def test_no_log_axis_has_a_tick_at_zero(made):
    for name, fig in made:
        for ax in fig.get_axes():
            assert ax.get_yscale() != "symlog", name
            if ax.get_yscale() == "log":
                low, high = ax.get_ylim()
                assert low > 0, (name, low)
                assert all(tick > 0 for tick in ax.get_yticks() if low <= tick <= high), name


def test_no_legend_entry_without_a_line(made):
    for name, fig in made:
        for handle in fig.legends[0].legend_handles:
            if isinstance(handle, Line2D):
                assert handle.get_linestyle() not in ("None", " ", "") or handle.get_marker() not in ("None", " ", ""), name


def _reference_and_learned(ax):
    lines = [line for line in ax.get_lines() if line.get_gid() != "bound"]
    reference = [line for line in lines if line.get_linestyle() == "--" and line.get_color() == "k"]
    solid = [line for line in lines if line.get_linestyle() == "-" and line.get_alpha() in (None, 1.0)]
    return reference, solid


@pytest.mark.parametrize("which", ["fig3", "fig5", "fig6_n2", "fig6_n7", "contact_policy"])
def test_reference_thin_dashed_and_above_the_learned_curve(made, which):
    fig = dict(made)[which]
    checked = 0
    for ax in _panels(fig):
        reference, solid = _reference_and_learned(ax)
        if not reference:
            continue
        for ref in reference:
            for line in solid:
                assert ref.get_linewidth() < line.get_linewidth() and ref.get_zorder() > line.get_zorder()
        checked += 1
    assert checked >= 2


def _loop_of(ax) -> str | None:
    """The controller whose errors a panel draws (the label of its data line), None for no data line."""
    labels = {line.get_label() for line in ax.get_lines() if line.get_gid() != "bound" and not line.get_label().startswith("t =")}
    assert len(labels) <= 1, labels
    return labels.pop() if labels else None


def _bounds_in(ax) -> tuple[list, list]:
    """The bound's lines and texts (gid ``"bound"``) in a panel."""
    return ([line for line in ax.get_lines() if line.get_gid() == "bound"],
            [text for text in ax.texts if text.get_gid() == "bound"])


@pytest.mark.parametrize("n", [2, 7])
def test_the_bound_is_drawn_on_the_dobs_error_panels_only(made, n):
    """The bound is the bounded DOB's: on each of the DOB's joint-error panels (a line, or its value where
    the line is off the panel's scale) and on no panel of another controller (PD crossing it is no
    violation of anything)."""
    fig = dict(made)[f"fig7_n{n}"]
    panels = {}
    for ax in _panels(fig):
        panels.setdefault(_loop_of(ax), []).append(ax)
    assert set(panels) == {"bounded DOB", "same controller, DOB off", "PD + nominal gravity"}
    for loop, axes in panels.items():
        assert len(axes) == n + 1, loop      # one panel per joint and |e|
        for ax in axes:
            lines, texts = _bounds_in(ax)
            if loop != "bounded DOB":
                assert not lines and not texts, (loop, ax.get_ylabel())
                continue
            assert {float(line.get_ydata()[0]) for line in lines} >= {0.003} or any("0.003 rad" in t.get_text()
                                                                                    for t in texts), ax.get_ylabel()
            assert all("bounded DOB's" in line.get_label() for line in lines if not line.get_label().startswith("_"))
    fig6 = dict(made)[f"fig6_n{n}"]
    error_panels = [ax for ax in _panels(fig6) if ax.get_ylabel().startswith("$|q - q_r|$")]
    assert len(error_panels) == 1 and {float(line.get_ydata()[0]) for line in _bounds_in(error_panels[0])[0]} == {0.003}


def test_fig7_joint_panels_are_scaled_to_the_errors_not_to_an_off_scale_bound(tmp_path):
    """The Panda contact run's case: errors of ~3e-3 rad under a bound of 0.1 rad. Each per-joint panel
    spans the errors (they fill at least 80 % of its height), the bound is written as its value there,
    and the |e| panel (log) still draws it as a line."""
    result = full_result(7, bound=0.1)
    result.loops = {"dob": SimpleNamespace(q=result.reference[:, :7] + 3e-3 * np.sin(np.linspace(0, 20, N_SAMPLES))[:, None]
                                           * np.linspace(0.5, 1.0, 7))}
    fig = figures.fig7_joint_errors(result, tmp_path / "7.png")
    panels = _panels(fig)
    assert len(panels) == 8
    for j, ax in enumerate(panels[:7]):
        error = result.loops["dob"].q[:, j] - result.reference[:, j]
        low, high = ax.get_ylim()
        assert (error.max() - error.min()) >= 0.8 * (high - low), (j, (low, high))
        lines, texts = _bounds_in(ax)
        assert not lines and len(texts) == 1 and "0.1 rad" in texts[0].get_text() and "off scale" in texts[0].get_text()
    lines, _ = _bounds_in(panels[7])
    assert panels[7].get_yscale() == "log" and [float(line.get_ydata()[0]) for line in lines] == [0.1]
    assert panels[7].get_ylim()[1] >= 0.1


def test_fig7_joint_panels_show_the_measured_errors_not_the_start_up(tmp_path):
    """A start-up transient 50x the errors after 5 s does not squash them: the per-joint panels span the
    errors after the 5 s mark (where they are measured) and say how far the start-up went."""
    samples = 800    # 8 s
    t = T * np.arange(samples)
    rng = np.random.default_rng(3)
    reference = np.zeros((samples, 4))
    error = 1e-4 * rng.standard_normal((samples, 2))
    error[:50] = 5e-3                                   # the first 0.5 s
    result = SimpleNamespace(cartesian=SimpleNamespace(t=t), reference=reference, loops={"dob": SimpleNamespace(q=error)},
                             design=SimpleNamespace(bound=0.003), metrics={"certified": True})
    fig = figures.fig7_joint_errors(result, tmp_path / "7.png")
    for j, ax in enumerate(_panels(fig)[:2]):
        after = error[t >= figures.MEASURED_AFTER_S, j]
        low, high = ax.get_ylim()
        assert high - low <= 1.3 * (after.max() - after.min()), (j, low, high)
        assert any("start-up peak 0.005 rad: clipped" in text.get_text() for text in ax.texts)
        assert any("0.003 rad" in text.get_text() for text in _bounds_in(ax)[1])   # 6x the errors: written


def test_fig7_without_a_design_bound_draws_none(tmp_path):
    fig = figures.fig7_joint_errors(full_result(2, bound=None), tmp_path / "7.png")
    assert not [line for ax in fig.get_axes() for line in ax.get_lines() if line.get_gid() == "bound"]


def test_round_off_samples_do_not_squash_the_error_log_axes(tmp_path):
    result = full_result(2)
    for log in result.loops.values():
        log.q[0] = result.reference[0, :2] + 1e-15   # t = 0: the loops start on the reference (round-off)
    for fig in (figures.fig6_joint_positions(result, tmp_path / "6.png"), figures.fig7_joint_errors(result, tmp_path / "7.png")):
        log_axes = [ax for ax in fig.get_axes() if ax.get_yscale() == "log"]
        assert len(log_axes) == (1 if fig.get_axes()[0].get_ylabel().startswith("$q") else len(result.loops))
        # the errors are >= ~1e-6 rad (1e-4 rad noise) except the one sample: the axis starts near there
        assert all(ax.get_ylim()[0] > 1e-9 for ax in log_axes)
