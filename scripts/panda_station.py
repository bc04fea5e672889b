#!/usr/bin/env python
"""The simulated Panda (diagrams/wiring/station.py) paced at real time on an LCM bus.

    python scripts/panda_station.py [--lcm-url URL] [--mode paper|contact] [--config FILE] [--duration S]
                                    [--wait S] [--out DIR]

Publishes ``PANDA_STATUS`` every T (stamped with the wall clock, ``joint_torque_external`` with the
driver's sign), reads ``PANDA_COMMAND`` (torque mode, full torque; a command older than
``hardware.expire_s`` or none gives the robot's own gravity compensation plus the driver's damping) and,
in paper mode, the simulation-only ``PANDA_SIM_TIP_FORCE``. Start it before or after the controller:
until the first command it publishes the arm at rest at q0 (up to ``--wait`` s); its clock starts at that
command, and it ends ``--duration`` s later or 1 s after the controller falls silent. The faults
``faults.status_stop_at`` / ``status_nan_at`` / ``status_wrong_joints_at`` and ``faults.payload_*`` act on
its clock. Writes ``DIR/station.csv`` and ``DIR/metrics.json`` (the worst lateness of its ticks).
docs/hardware.md.
"""
from __future__ import annotations

import sys

from diagrams import cli
from diagrams.run.realtime_runs import DEFAULT_LCM_URL, lcm_bus, realtime_scenario, run_station
from systems.robot import load_robot


def main(argv: list[str] | None = None) -> int:
    parser = cli.ArgumentParser(description=__doc__)
    parser.add_argument("--lcm-url", default=DEFAULT_LCM_URL,
                        help=f"LCM URL (default {DEFAULT_LCM_URL}; memq:// only within one process)")
    parser.add_argument("--mode", choices=("paper", "contact"), default="paper", help="paper (default) or contact")
    parser.add_argument("--config", default=None, help="scenario JSON on top of the mode's Panda scenario")
    parser.add_argument("--duration", type=cli.positive_float, default=60.0,
                        help="seconds to run after the first command (default 60)")
    parser.add_argument("--wait", type=cli.positive_float, default=120.0,
                        help="seconds to wait for the first command (default 120)")
    parser.add_argument("--out", default="out/panda_station", help="output directory (default out/panda_station)")
    args = parser.parse_args(argv)
    config = realtime_scenario(args.mode, args.config, args.duration)
    out = cli.make_output_directory(args.out)
    lcm = lcm_bus(args.lcm_url)
    robot = load_robot(config.robot)
    print(f"station: {args.mode} mode on {args.lcm_url}, waiting up to {args.wait:g} s for the controller",
          file=sys.stderr)
    try:
        metrics = run_station(config, lcm, robot, args.duration, args.mode, args.wait, out)
    except KeyboardInterrupt:
        print("station: interrupted", file=sys.stderr)
        return 130
    print(f"station: {metrics['ticks_simulated']} ticks simulated, worst lateness {metrics['worst_lateness_ms']:.2f} ms "
          f"(99th percentile {metrics['p99_lateness_ms']:.2f} ms), tick cost median {metrics['tick_cost_ms_median']:.2f} "
          f"ms, max {metrics['tick_cost_ms_max']:.2f} ms; ended: {metrics['ended']}; wrote {out}/", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(cli.run(main))
