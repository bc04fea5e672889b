"""Running diagrams: the divergence monitor, simulation, replay of a recorded Cartesian side, calibration and the certificate check."""
