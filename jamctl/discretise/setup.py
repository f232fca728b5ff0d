"""The numeric set-up of one run: what the discretised model needs, built from a scene by
:func:`jamctl.discretise.reduction.build_setup` and consumed by the solvers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jamctl.model.equations import DEFAULT_SHAPE


@dataclass
class Setup:
    """Everything numeric a simulation needs (built from a scene by :mod:`jamctl.scene`)."""

    cells: int
    reduction: str
    a0: np.ndarray  # (cells, n) initial orientation vectors
    rg: np.ndarray  # (cells,) aspect ratio per cell
    mu_s: float
    mu_1: float
    beta: float
    H_over_d: float
    alpha: float
    coupling: bool
    tau_scale: float  # tau_cr^s in units of sigma_n (levels multiply it)
    omega_ref: float  # steady rate before the reversal, d gamma / d t_hat
    jam_criterion: str = "margin"  # "margin" (stress, Eq. 7) or "rate"
    jam_margin: float = 1e-6  # stress-margin tolerance (jamctl.solvers.jamming)
    jam_rate_fraction: float = 1e-3  # rate criterion: x omega_ref
    reltol: float = 1e-8
    abstol: float = 1e-10
    output_dt: float = 1.0
    shape: tuple = DEFAULT_SHAPE  # Eq. (5) shape vector (jamctl.model.equations.SHAPE_VECTOR)
    sensitivities: bool = False  # summaries: exact derivatives of the held jam (jamming.py)
    steady_start: bool = True  # the layer starts in the steady state of the pre-shear
