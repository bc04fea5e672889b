"""Single-axis exploration study of the Q-learning impedance learner (numpy only, no Drake diagram).

Runs the library's own :class:`systems.qlearning.AxisLearner`, :class:`ExplorationScheduler` and
:class:`ExplorationSignal` in a plain loop on the paper's environment, eq. (69):
``x(k+1) = Ae(k) x(k) + Be(k) fe(k)``, ``Ae = 1 - T Ke/Ce``, ``Be = -T/Ce``, T = 0.01, Ke = 0.4,
``Ce(k) = 0.1 (sin(5e-4 k) + 1.1)``; exosystem Wd = Ud = 1, sigma = 0.05 m; x(0) = 0, L0 = 0
(docs/theory.md §2, §4; results in docs/exploration_study.md, entry point
``scripts/study_exploration.py``).

Measured per run (2 periods = 25132 steps by default):
- relative gain error ``|L(k) - L*(k)| / |L*(k)|`` (L*: frozen-time discounted LQR gain, DARE),
  median and max over the second period;
- max ``|x(k+1) - x(k)|`` after the first 100 samples (how far the reference jumps per sample);
- cost ratio: accumulated stage cost of the learned loop / that of an LQR loop driven by the same
  exploration sequence (the LQR loop runs its own scheduler on its own measurements and applies
  L*(k)); whole run;
- microseconds per learner update.
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from systems.qlearning import (
    AxisLearner,
    ExplorationConfig,
    ExplorationScheduler,
    ExplorationSignal,
    LearnerConfig,
    augmented_system,
    augmented_weights,
    discounted_lqr_gain,
)

T = 0.01
KE = 0.4
PERIOD = int(round(2 * math.pi / 5e-4))      # 12566 samples


def paper_damping(k: int) -> float:
    return 0.1 * (math.sin(5e-4 * k) + 1.1)


def lqr_gains(n_steps: int, learner: LearnerConfig, damping=paper_damping, Wd=1.0, Ud=1.0) -> np.ndarray:
    """Frozen-time L*(k) for k = 0 .. n_steps-1, shape (n_steps, 1 + m)."""
    Sbar, Rbar = augmented_weights(learner.S, learner.R, Ud)
    gains = []
    for k in range(n_steps):
        Ce = damping(k)
        A, B = augmented_system(1 - T * KE / Ce, -T / Ce, Wd)
        gains.append(discounted_lqr_gain(A, B, Sbar, Rbar, learner.gamma)[0])
    return np.array(gains)


def _run_loop(learner: AxisLearner, signal: ExplorationSignal, exploration_config: ExplorationConfig,
              L_star: np.ndarray, n_steps: int, damping, sigma0, learned: bool) -> dict:
    """One closed loop on the eq. (69) environment: the learner's gain (``learned``) or the
    frozen-time LQR gain L*(k); stops at the first non-finite gain or |x| > 1 km."""
    scheduler = ExplorationScheduler(exploration_config)
    s_state, l_state = scheduler.initial_state(), learner.initial_state()
    x, sigma = 0.0, np.atleast_1d(np.asarray(sigma0, dtype=float)).copy()
    gains, xs = np.empty((n_steps, learner.n_eta)), np.empty(n_steps + 1)
    xs[0] = x
    cost, update_time, diverged = 0.0, 0.0, None
    L = learner.gain(l_state)
    for k in range(n_steps):
        Ce = damping(k)
        Ae, Be = 1.0 - T * KE / Ce, -T / Ce
        eta = np.concatenate(([x], sigma))
        gain = L if learned else L_star[k]
        gains[k] = gain
        fe = -float(gain @ eta) + scheduler.amplitude(s_state) * signal.unit(k)[0]
        cost += learner.stage_cost(eta, fe)
        x_next, sigma_next = Ae * x + Be * fe, learner.Wd @ sigma
        s_state = scheduler.update(s_state, x, fe, x_next)
        if learned:
            t0 = time.perf_counter()
            l_state = learner.update(l_state, eta, fe, np.concatenate(([x_next], sigma_next)))
            update_time += time.perf_counter() - t0
            L = learner.gain(l_state)
            if diverged is None and learner.diverged(l_state) is not None:
                diverged = f"k={k}: {learner.diverged(l_state)}"
            if not np.all(np.isfinite(L)) or abs(x_next) > 1e3:
                diverged = diverged or f"k={k}: closed loop unstable (|x| = {abs(x_next):.3g} m)"
                gains[k + 1:], xs[k + 1:], cost = np.nan, np.nan, math.inf
                break
        x, sigma = x_next, sigma_next
        xs[k + 1] = x
    return dict(gains=gains, x=xs, cost=cost, us_per_update=update_time / max(k + 1, 1) * 1e6,
                diverged=diverged, state=l_state)


def _max_step(x: np.ndarray, skip: int) -> float:
    """max |x(k+1) - x(k)| after the first ``skip`` samples (inf when the loop was lost)."""
    steps = np.abs(np.diff(x))[skip:]
    return float(np.max(np.where(np.isfinite(steps), steps, np.inf)))


def simulate(
    learner_config: LearnerConfig | None = None,
    exploration_config: ExplorationConfig | None = None,
    n_steps: int = 2 * PERIOD,
    damping=paper_damping,
    sigma0=0.05,
    Wd=1.0,
    Ud=1.0,
    L_star: np.ndarray | None = None,
    baseline: bool = True,
    skip_jump: int = 100,
) -> dict:
    """Learned loop (and optionally the LQR loop) on one axis; returns the metrics and traces."""
    learner_config = learner_config or LearnerConfig()
    exploration_config = exploration_config or ExplorationConfig()
    learner = AxisLearner(learner_config, Wd, Ud)
    signal = ExplorationSignal(exploration_config, 1)
    if L_star is None:
        L_star = lqr_gains(n_steps, learner_config, damping, Wd, Ud)
    loop = dict(learner=learner, signal=signal, exploration_config=exploration_config, L_star=L_star,
                n_steps=n_steps, damping=damping, sigma0=sigma0)
    learned = _run_loop(**loop, learned=True)
    error = np.linalg.norm(learned["gains"] - L_star, axis=1) / np.linalg.norm(L_star, axis=1)
    error = np.where(np.isfinite(error), error, np.inf)
    second = error[min(PERIOD, n_steps // 2):]
    result = dict(learned=learned, L_star=L_star, error=error, median_error=float(np.median(second)),
                  max_error=float(np.max(second)), max_step=_max_step(learned["x"], skip_jump),
                  us_per_update=learned["us_per_update"], diverged=learned["diverged"])
    if baseline:
        lqr = _run_loop(**loop, learned=False)
        result.update(lqr=lqr, cost_ratio=learned["cost"] / lqr["cost"], lqr_max_step=_max_step(lqr["x"], skip_jump))
    return result


def first_within(error: np.ndarray, tolerance: float) -> int | None:
    """First k from which the error stays below tolerance for the rest of the run."""
    above = np.nonzero(~(error < tolerance))[0]
    if above.size == 0:
        return 0
    return None if above[-1] + 1 >= error.size else int(above[-1] + 1)


def row(name: str, learner: LearnerConfig, exploration: ExplorationConfig, seeds, L_star) -> list[dict]:
    out = []
    for seed in seeds:
        res = simulate(learner, dataclasses.replace(exploration, seed=seed), L_star=L_star)
        within = first_within(res["error"], 0.01)
        out.append(dict(name=name, seed=seed, median=res["median_error"], max=res["max_error"],
                        step=res["max_step"], ratio=res.get("cost_ratio", math.nan),
                        us=res["us_per_update"], diverged=res["diverged"],
                        first_1pct=int(np.argmax(res["error"] < 0.01)) if np.any(res["error"] < 0.01) else None,
                        within=within))
        print(f"  {name:34s} seed {seed}: median {100*out[-1]['median']:7.3f} %  max {100*out[-1]['max']:8.3f} %  "
              f"step {1e3*out[-1]['step']:6.2f} mm  cost ratio {out[-1]['ratio']:7.4f}  "
              f"first <1 % at k={out[-1]['first_1pct']}  {out[-1]['us']:5.1f} us/update  {out[-1]['diverged'] or ''}",
              flush=True)
    return out


def summary(rows: list[dict]) -> str:
    med = np.array([r["median"] for r in rows])
    mx = np.array([r["max"] for r in rows])
    st = np.array([r["step"] for r in rows])
    ra = np.array([r["ratio"] for r in rows])
    div = sum(r["diverged"] is not None for r in rows)
    firsts = [r["first_1pct"] for r in rows if r["first_1pct"] is not None]
    first = f"{int(np.median(firsts))}" if len(firsts) == len(rows) else "-"
    def pct(v):
        return "inf" if not np.isfinite(v) else (f"{100*v:.3g} %" if v < 10 else f"{v:.3g} (x100 %)")
    return (f"| {rows[0]['name']} | {pct(np.median(med))} ({pct(med.max())}) | {pct(np.median(mx))} ({pct(mx.max())}) "
            f"| {1e3*np.median(st):.2f} ({1e3*st.max():.2f}) | {np.median(ra):.4f} ({ra.max():.4f}) | {first} "
            f"| {div}/{len(rows)} |")


def study_designs(quick: bool = False) -> list[tuple[str, LearnerConfig, ExplorationConfig]]:
    """The (name, learner, exploration) rows of docs/exploration_study.md (``quick``: the default only)."""
    # the constant memory this table was measured with (docs/decisions.md, adaptive memory; the
    # library's default is ``memory="adaptive"``, docs/environment_study.md)
    base_l = LearnerConfig(memory="fixed", step_clip=math.inf, trend_gain=0.0)
    base_e = ExplorationConfig()
    designs = [("default: lstdq, scheduled J=2 mm", base_l, base_e)]
    if not quick:
        designs += [
            ("scheduled J=1 mm", base_l, dataclasses.replace(base_e, target_step_m=0.001)),
            ("scheduled J=3 mm", base_l, dataclasses.replace(base_e, target_step_m=0.003)),
            ("white 0.02 N", base_l, dataclasses.replace(base_e, kind="white", std=0.02)),
            ("white 0.005 N", base_l, dataclasses.replace(base_e, kind="white", std=0.005)),
            ("20 sines 0.2-10 Hz 3.2 mN", base_l, dataclasses.replace(base_e, kind="sines", std=0.0032)),
            ("alpha 0.95", dataclasses.replace(base_l, alpha=0.95), base_e),
            ("alpha 0.99", dataclasses.replace(base_l, alpha=0.99), base_e),
            ("soft 0.97", dataclasses.replace(base_l, soft_update=0.97), base_e),
            ("alpha 0.85", dataclasses.replace(base_l, alpha=0.85), base_e),
            ("soft 0.9", dataclasses.replace(base_l, soft_update=0.9), base_e),
            ("evaluate greedy", dataclasses.replace(base_l, evaluate="greedy"), base_e),
            ("vi_stat", dataclasses.replace(base_l, method="vi_stat"), base_e),
            ("paper (eqs. 30-38)", dataclasses.replace(base_l, method="paper"), base_e),
            ("paper, c0 1e4", dataclasses.replace(base_l, method="paper", prior=1e4), base_e),
            ("paper, c0 1e4, warm-up 500", dataclasses.replace(base_l, method="paper", prior=1e4, warmup_steps=500),
             base_e),
            ("paper, c0 1e4, white 0.1 N", dataclasses.replace(base_l, method="paper", prior=1e4),
             dataclasses.replace(base_e, kind="white", std=0.1)),
        ]
    return designs


def run_study(n_seeds: int = 5, quick: bool = False) -> list[str]:
    """Run every design on seeds 0 .. n_seeds-1 (one progress line per run on stdout) and return
    the Markdown table rows (medians over seeds, worst seed in brackets)."""
    seeds = list(range(n_seeds))
    L_star = lqr_gains(2 * PERIOD, LearnerConfig())
    return [summary(row(name, learner, exploration, seeds, L_star))
            for name, learner, exploration in study_designs(quick)]
