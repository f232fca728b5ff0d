"""Jamming phase diagrams from the strain-space model.

(a) jam / flow over (r_g, |tau_b|/tau_cr^s): the boundary ``tau_cr^max(r_g)`` is traced by
continuation in r_g (each fold solve warm-started from its neighbour: steady state and the strain
of the maximum), the map coloured by gamma_cr (exact roots per point);
(b) the threshold when the reversal follows a finite pre-shear gamma_0 from an isotropic start.

Chunk functions are module level so that every executor (``jamctl.sweep``) can run them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jamctl.model import equations as model
from jamctl.model import strain
from jamctl.solvers.critical import Reversal


@dataclass(frozen=True)
class Settings:
    mu_s: float = 0.38
    coupling: bool = True
    tol: float = strain.DEFAULT_TOL
    shape: tuple = model.DEFAULT_SHAPE  # Eq. (5) shape vector


def boundary_chunk(job: list) -> list[dict]:
    """Continuation along the sorted r_g of one chunk: ``[(rg, levels, settings), ...]``."""
    out, prev = [], None
    for rg, levels, st in job:
        guess = prev["a_steady"] if prev is not None and abs(rg - prev["rg"]) <= 0.1 else None
        R = Reversal(rg, st.mu_s, st.coupling, tol=st.tol, steady_guess=guess, shape=st.shape)
        fold = None
        if prev is not None and prev["gamma_at_max"] > 0:
            fold = R.fold_max(prev["gamma_at_max"])
        if fold is None:
            ex = R.extrema()
            g_max, t_max, how = ex["gamma_at_max"], ex["tau_cr_max_ratio"], "bracketed"
        else:
            (g_max, t_max), how = fold, "continuation"
        out.append(
            {
                "rg": rg,
                "tau_cr_max_ratio": t_max,
                "gamma_at_max": g_max,
                "solve": how,
                "gamma_cr": [R.gamma_cr(lv) for lv in levels],
                "a_steady": R.a_steady,
            }
        )
        prev = out[-1]
    for o in out:
        o["a_steady"] = o["a_steady"].tolist()
    return out


def preshear_chunk(job: list) -> list[dict]:
    """Threshold after a pre-shear gamma_0 from isotropy: ``[(gamma0, rg, settings), ...]``."""
    out = []
    for g0, rg, st in job:
        a0 = strain.integrate(
            np.array([1 / 3, 1 / 3, 0.0]), -1.0, g0, rg, st.mu_s, st.coupling, tol=st.tol,
            shape=st.shape,
        )  # fmt: skip
        R = Reversal(rg, st.mu_s, st.coupling, a0=a0, tol=st.tol, shape=st.shape)
        ex = R.extrema()
        tau_pre = strain.critical_shear(a0, -1.0, rg, st.mu_s, st.coupling, shape=st.shape)
        tau_pre /= R.tau_s
        out.append(
            {
                "gamma0": g0,
                "rg": rg,
                "threshold_ratio": ex["tau_cr_max_ratio"],
                "threshold_over_pre": ex["tau_cr_max_ratio"] / tau_pre,
                "gamma_at_max": ex["gamma_at_max"],
            }
        )
    return out
