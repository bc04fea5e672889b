"""Building the diagrams: the Cartesian loop, the full cascade, contact mode (pure wiring, no running)."""
