"""The bracketing grid of a reversal (Figs. 2 and 3): the strain path after the reversal,
sampled chunk by chunk, with ``tau_cr`` (Eq. 7) and its first three strain derivatives at every
point, extended only as far as a bracket needs. It brackets the critical quantities; it never
answers them (the roots are refined by :mod:`.strain_roots`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from jamctl.errors import SolverError
from jamctl.model import admissible, strain
from jamctl.model.columns import on_columns

#: Strain per bracketing chunk and grid points per chunk.
CHUNK, CHUNK_POINTS = 4.0, 32
#: The search for the extrema gives up beyond this strain (reported, not hidden).
GAMMA_SEARCH_MAX = 400.0


@dataclass
class StrainScan:
    """Grid of the path from ``a0`` sheared along ``s`` (strain-model parameters ``q``);
    ``tau_s`` normalises tau_cr. The first chunk is integrated on construction."""

    a0: np.ndarray
    s: float
    q: list
    tau_s: float
    tol: float
    integrator: str = "cvodes"
    steps: int = 0
    gamma: np.ndarray = field(init=False)  # grid strains (K,)
    states: np.ndarray = field(init=False)  # orientation at each grid strain (K, 3)
    derivs: np.ndarray = field(init=False)  # [tau_cr, g, g2, g3] per grid point (K, 4)

    def __post_init__(self):
        self.gamma, self.states = np.array([0.0]), np.array([self.a0], float)
        self.derivs = self._derivs(self.states)
        self.extend()

    @property
    def slope(self) -> np.ndarray:
        """``g = d tau_cr / d gamma`` on the grid."""
        return self.derivs[:, 1]

    @property
    def ratio(self) -> np.ndarray:
        """``tau_cr / tau_cr^s`` on the grid."""
        return self.derivs[:, 0] / self.tau_s

    def extend(self) -> None:
        """Append one chunk of the strain path (CHUNK strain, CHUNK_POINTS points)."""
        rg = self.q[0]
        if self.gamma[-1] >= GAMMA_SEARCH_MAX:
            raise SolverError(
                f"critical shear: no bracket within gamma <= {GAMMA_SEARCH_MAX:g} (rg={rg})"
            )
        q = self.q
        g, X = strain.trajectory(
            self.states[-1], self.s, CHUNK, q[0], q[1], bool(q[2]), npts=CHUNK_POINTS,
            tol=self.tol, method=self.integrator, steps=self.steps, shape=q[3:],
        )  # fmt: skip
        self.gamma = np.r_[self.gamma, self.gamma[-1] + g[1:]]
        self.states = np.vstack([self.states, X[1:]])
        self.derivs = np.vstack([self.derivs, self._derivs(X[1:])])

    def _derivs(self, X) -> np.ndarray:
        """``[tau_cr, g, g2, g3]`` (K, 4) at the states ``X`` (K, 3), checked finite."""
        fn = strain.strain_functions("planar")
        D = on_columns(fn.derivs, len(X), np.asarray(X, float).T, self.s, self.q)[0].T
        if not np.all(np.isfinite(D)):
            raise SolverError(
                f"critical shear: non-finite values on the strain path (rg={self.q[0]})"
            )
        admissible.check_critical_shear(D[:, 0], "critical shear after the reversal",
                                        strain.q_context(self.q))  # fmt: skip
        return D

    def bracket_max(self) -> int | None:
        """Grid index k with g(k) > 0 >= g(k+1) (the first maximum), or None if g(0) <= 0."""
        if self.slope[0] <= 0:
            return None
        while True:
            idx = np.nonzero(self.slope[1:] <= 0)[0]
            if len(idx):
                return int(idx[0])
            self.extend()

    def bracket_min(self, k_max: int | None) -> int:
        """Grid index k with g(k) < 0 <= g(k+1) after the first maximum."""
        start = 0 if k_max is None else k_max + 1
        while True:
            idx = np.nonzero(self.slope[start + 1 :] >= 0)[0]
            if len(idx):
                return start + int(idx[0])
            self.extend()
