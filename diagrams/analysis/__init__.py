"""Systems analysis: linearisation of the closed loop, eigenvalues."""
