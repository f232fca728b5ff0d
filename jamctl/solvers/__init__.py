"""Solvers on the one symbolic model: time integration (IDAS), critical shear and phase diagrams
(root finding, continuation), traction protocol design (optimal control), sweeps."""
