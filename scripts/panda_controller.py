#!/usr/bin/env python
"""The DOB controller as a real-time LCM client of a Panda (docs/hardware.md).

    python scripts/panda_controller.py [--lcm-url URL] [--mode paper|contact] [--config FILE]
                                       [--design dob_design.json] [--duration S] [--out DIR]

The design: ``--design`` loads a certified ``dob_design.json`` (of a ``--transport lcm`` run), re-checked
with numpy against the controller's model before use (a design that fails its certificate is refused with
one ``error:`` line); without it the DOB is designed at start (progress lines) at ``dob.wbar`` /
``dob.dbar`` of ``--config``, or at the Panda's calibrated bounds 8.53 / 0.395 N m (docs/robots.md).
Then it waits up to ``hardware.first_status_timeout_s`` for the first ``PANDA_STATUS`` (start it before
or after the station), refuses to start (one ``error:`` line, exit 2) on a status it cannot use or q more
than ``hardware.q0_tolerance_rad`` from q0, and runs paced at T: commands are full torques
(drake-franka-driver ``--control_mode=torque --remove_gravity_compensation``) stamped with the wall clock
when published. Every end (the end of ``--duration``, Ctrl-C, a safety stop) sends the driver's hold for
``hardware.stop_hold_s`` and then stops publishing; a safety stop (stale or unusable status, a joint
limit, contact mode's force-sign check) exits 2. Writes ``DIR/commands.csv`` and ``DIR/metrics.json``.
"""
from __future__ import annotations

import sys

from diagrams import cli
from diagrams.run.realtime_runs import (DEFAULT_BOUNDS, DEFAULT_LCM_URL, design_with_progress, lcm_bus,
                                        load_design_file, realtime_scenario, run_controller)
from systems.nominal_model import nominal_model_from_robot
from systems.panda_stops import InterruptedStop, SafetyStop
from systems.robot import load_robot


def _say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = cli.ArgumentParser(description=__doc__)
    parser.add_argument("--lcm-url", default=DEFAULT_LCM_URL, help=f"LCM URL of the robot's bus (default {DEFAULT_LCM_URL})")
    parser.add_argument("--mode", choices=("paper", "contact"), default="paper", help="paper (default) or contact")
    parser.add_argument("--config", default=None, help="scenario JSON on top of the mode's Panda scenario")
    parser.add_argument("--design", default=None, help="a certified dob_design.json to load instead of designing")
    parser.add_argument("--duration", type=cli.positive_float, default=60.0, help="seconds to run (default 60)")
    parser.add_argument("--out", default="out/panda_controller", help="output directory (default out/panda_controller)")
    args = parser.parse_args(argv)
    config = realtime_scenario(args.mode, args.config, args.duration)
    out = cli.make_output_directory(args.out)
    robot = load_robot(config.robot)
    model = nominal_model_from_robot(robot, config.T)
    if args.design is not None:
        design = load_design_file(args.design, model)
        _say(f"controller: {args.design}: certificate re-checked with numpy, bound {design.bound:.5g} rad")
    else:
        given = config.dob.wbar is not None and config.dob.dbar is not None
        wbar, dbar = (config.dob.wbar, config.dob.dbar) if given else DEFAULT_BOUNDS
        design = design_with_progress(config, robot, model, wbar, dbar, _say)
    lcm = lcm_bus(args.lcm_url)
    _say(f"controller: {args.mode} mode on {args.lcm_url}, waiting up to "
         f"{config.hardware.first_status_timeout_s:g} s for the first status")
    try:
        metrics = run_controller(config, lcm, robot, design, model, args.duration, args.mode, out)
    except InterruptedStop as error:
        _say(f"controller: {error}; the hold was sent (metrics in {out}/)")
        return 130
    except SafetyStop as error:
        _say(f"controller: stopped: {error}; the hold was sent (metrics in {out}/metrics.json)")
        return 2
    _say(f"controller: {metrics['commands']} commands, every stamp within {metrics['max_stamp_to_publish_ms']:.3f} "
         f"ms of the wall clock at publishing, max status age {metrics['max_status_age_s']:.3f} s, worst lateness "
         f"{metrics['worst_lateness_ms']:.2f} ms; the end-of-run hold was sent; wrote {out}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(cli.run(main))
