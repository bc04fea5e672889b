"""Your own diagram from the library's blocks: a sine set point, a stiffness step, Q-learning vs LQR.
Run: python scripts/custom_diagram.py --out out/custom --duration 120"""
import sys

import matplotlib.pyplot as plt
import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from diagrams import cli
from systems.environment import Environment, StepProfile
from systems.exosystem import ExosystemConfig, ReferenceExosystem
from systems.impedance import LqrImpedance, QLearningImpedance
from systems.qlearning import ExplorationConfig, LearnerConfig


def main(argv=None) -> int:
    parser = cli.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="out/custom", help="output directory; the figure is DIR/custom_diagram.png "
                        "(default: %(default)s)")
    parser.add_argument("--duration", type=cli.positive_float, default=120.0,
                        help="simulated seconds; the stiffness steps at half of it (default: %(default)g)")
    args = parser.parse_args(argv)
    out = cli.output_directory(args.out)
    T, steps = 0.01, int(round(args.duration / 0.01))   # sample period [s], number of samples
    # xd(k) = 0.03 sin(2 pi 0.05 k T) [m] on one axis, from a 2x2 rotation exosystem (eq. 7; m = 2, eta = [x; sigma]).
    exo = ExosystemConfig.sine(amplitude=0.03, frequency_hz=0.05, T=T, n_axes=1)
    # The environment (eq. 1) stiffens from Ke = 0.4 to 1.2 N/m halfway through; damping Ce = 0.11 N s/m.
    profile = StepProfile(step_k=steps // 2, Ce_before=0.11, Ke_before=0.4, Ce_after=0.11, Ke_after=1.2)
    builder = DiagramBuilder()
    exosystem = builder.AddNamedSystem("exosystem", ReferenceExosystem(exo, T))
    logs = {}
    for name, Block in (("qlearning", QLearningImpedance), ("lqr", LqrImpedance)):   # two loops, same inputs
        env = builder.AddNamedSystem(f"env_{name}", Environment(profile, T, x0=(0.0,)))
        imp = builder.AddNamedSystem(name, Block(exo, LearnerConfig(), ExplorationConfig(seed=1), T))
        builder.Connect(env.GetOutputPort("position"), imp.GetInputPort("position"))
        builder.Connect(exosystem.GetOutputPort("sigma"), imp.GetInputPort("sigma"))
        builder.Connect(imp.GetOutputPort("interaction_force"), env.GetInputPort("interaction_force"))
        if name == "lqr":   # the LQR twin is told the true (Ae, Be); Q-learning only sees x and fe
            builder.Connect(env.GetOutputPort("oracle"), imp.GetInputPort("oracle"))
        logs[name] = {port: LogVectorOutput(system.GetOutputPort(port), builder, T)
                      for system, port in ((env, "position"), (imp, "interaction_force"), (imp, "gain"))}
    xd_log = LogVectorOutput(exosystem.GetOutputPort("desired_position"), builder, T)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(args.duration)
    ctx = simulator.get_context()   # the loggers' data live in the context
    data = {n: {port: log.FindLog(ctx).data() for port, log in ports.items()} for n, ports in logs.items()}
    t, xd = xd_log.FindLog(ctx).sample_times(), xd_log.FindLog(ctx).data()[0]
    # Q-learning drawn last (on top) in colour, LQR under it in thick grey: both stay visible
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    styles = {"lqr": dict(color="0.6", lw=2.5, label="LQR (knows Ae, Be)"),
              "qlearning": dict(color="C0", lw=0.8, label="Q-learning")}
    axes[0].plot(t, xd, "k--", lw=1.0, label="desired $x_d$")
    axes[1].plot(t, data["qlearning"]["interaction_force"][0], color="C0", lw=0.3, alpha=0.3,
                 label="Q-learning, per sample (exploration)")
    window = np.ones(100) / 100   # 1 s mean: the exploration dither hides the policy's force
    for name in ("lqr", "qlearning"):
        axes[0].plot(t, data[name]["position"][0], **styles[name])
        axes[1].plot(t, np.convolve(data[name]["interaction_force"][0], window, mode="same"),
                     **{**styles[name], "label": styles[name]["label"] + ", 1 s mean"})
        for i, gain in enumerate(data[name]["gain"]):
            axes[2].plot(t, gain, **{**styles[name], "label": f"$L_{i + 1}$ {styles[name]['label']}"},
                         ls=("-", "--", ":")[i % 3])
    for ax, label in zip(axes, ("x [m]", "$f_e$ [N]", "gain L")):
        ax.set_ylabel(label), ax.grid(alpha=0.3)
        ax.axvline(args.duration / 2, color="r", lw=0.8, label="Ke step 0.4 -> 1.2 N/m")
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    axes[2].set_xlabel("t [s]")
    cli.make_output_directory(out)
    fig.tight_layout(), fig.savefig(out / "custom_diagram.png", dpi=110)
    plt.close(fig)
    L, L_lqr = data["qlearning"]["gain"][:, -1], data["lqr"]["gain"][:, -1]
    rms = np.sqrt(np.mean((data["qlearning"]["position"][0] - xd)[-steps // 4:] ** 2))   # last quarter of the run
    print(f"final gain: Q-learning {np.round(L, 3)}, LQR {np.round(L_lqr, 3)}; RMS(x - xd) {rms:.4f} m")
    print(f"wrote {out / 'custom_diagram.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(cli.run(main))
