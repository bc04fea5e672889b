"""Studies built on the runs: sweeps, robustness (Monte-Carlo), environment grid, exploration, contact noise."""
