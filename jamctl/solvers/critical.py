"""Critical shear after a reversal (Eq. 7 along dA/dgamma = F(A, s)): Figs. 2 and 3.

The critical quantities are roots or optima, computed to a requested tolerance, never read off a
sampled grid (the grid only brackets them):

* ``tau_cr^max`` and ``tau_cr^min``: roots of ``g = dtau_cr/dgamma = grad(tau_cr) . F`` (exact,
  from the symbolic model), with ``dg/dgamma = grad(g) . F``; or, as a check, the NLP
  ``max_gamma tau_cr(A(gamma))`` solved by IPOPT through the CVODES integrator (``method="nlp"``);
* ``gamma_cr(level)``: first root of ``tau_cr(gamma)/tau_cr^s - level``.

The pieces: the bracketing grid (:mod:`.strain_scan`), the roots (:mod:`.strain_roots`: Newton
from a quintic Hermite guess on the bracket, each iterate integrating the strain ODE from the
bracket's left end, so the derivative along the path is exact) and the NLP check
(:mod:`.critical_nlp`). :class:`Reversal` holds one shape's problem and its answers.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from jamctl.model import admissible, strain
from jamctl.model import equations as model
from jamctl.model.columns import on_columns
from jamctl.model.strain import SolverError, strain_functions
from jamctl.solvers.strain_roots import newton_roots
from jamctl.solvers.strain_scan import StrainScan

#: Below these |r_g| the curve is flat in double precision and its extrema cannot be located
#: (their strains are round-off). With the normal-stress coupling the curve deviates from 1 by
#: about 0.93 r_g^2; its extrema's strains, against their limits at r_g -> 0 (2.43710), are off
#: by 3e-4 at |r_g| = 1e-10, by 1.5e-2 at 1e-11 and by 0.8 at 1e-12. Without it the deviation
#: goes as r_g^3 (0.03 r_g^3 at the maximum): the strains are off by 4e-5 at 1e-6 and 3e-3 at
#: 1e-7, and below about 3e-10 the round-off slopes never change sign (no bracket).
FLAT_RG = {True: 1e-10, False: 1e-6}


def is_flat(rg: float, coupling: bool) -> bool:
    """Is the curve of shape ``rg`` flat in double precision (|r_g| below :data:`FLAT_RG`)?"""
    return abs(rg) < FLAT_RG[bool(coupling)]


@dataclass
class Reversal:
    """A homogeneous shear reversal: steady state in direction ``-s``, then sheared along ``s``.

    ``a0`` overrides the start state (e.g. a finite pre-shear from isotropy); the critical shear
    is always normalised by ``tau_cr^s`` of the steady state in direction ``-s``.
    """

    rg: float
    mu_s: float = 0.38
    coupling: bool = True
    s: float = 1.0
    a0: np.ndarray | None = None
    tol: float = strain.DEFAULT_TOL
    steady_guess: np.ndarray | None = None
    integrator: str = "cvodes"  # or "rk" / "collocation" (work-precision studies)
    steps: int = 0  # elements per 1/8 strain for the fixed-step integrators
    shape: tuple = model.DEFAULT_SHAPE  # Eq. (5) shape vector (model.SHAPE_VECTOR)
    a_steady: np.ndarray = field(init=False)
    tau_s: float = field(init=False)
    Ap_s: float = field(init=False)

    def __post_init__(self):
        self.shape = tuple(map(float, self.shape))
        self.a_steady = strain.steady_state(
            self.rg, -self.s, guess=self.steady_guess, tol=min(self.tol, 1e-12), shape=self.shape
        )
        self.a0 = self.a_steady if self.a0 is None else np.asarray(self.a0, float)
        self.q = strain._q(self.rg, self.mu_s, self.coupling, self.shape)
        self.fn = strain_functions("planar")
        self.tau_s = float(self.fn.tau_cr(self.a_steady, -self.s, self.q))
        admissible.check_critical_shear(self.tau_s, "steady critical shear tau_cr^s",
                                        strain.q_context(self.q))  # fmt: skip
        self.Ap_s = float(self.a_steady[0] + self.a_steady[1])
        self._max_cache = {}

    # ---- evaluations ------------------------------------------------------------------------
    def state(self, gamma: float, a_from=None, gamma_from: float = 0.0) -> np.ndarray:
        """Orientation at strain gamma after the reversal (from ``a_from`` at ``gamma_from``)."""
        a = self.a0 if a_from is None else a_from
        return strain.integrate(
            a,
            self.s,
            gamma - gamma_from,
            self.rg,
            self.mu_s,
            self.coupling,
            tol=self.tol,
            method=self.integrator,
            steps=self.steps,
            shape=self.shape,
        )

    def ratio(self, a) -> float:
        """``tau_cr / tau_cr^s`` at state a (traction direction s)."""
        return float(self.fn.tau_cr(a, self.s, self.q)) / self.tau_s

    def curves(self, gamma_end: float = 20.0, npts: int = 400):
        """Sampled ``gamma, tau_cr/tau_cr^s, A_p/A_p^s, states`` for Figs. 2 and 3."""
        gam, X = strain.trajectory(
            self.a0,
            self.s,
            gamma_end,
            self.rg,
            self.mu_s,
            self.coupling,
            npts=npts,
            tol=self.tol,
            method=self.integrator,
            steps=self.steps,
            shape=self.shape,
        )
        tau = on_columns(self.fn.tau_cr, len(gam), X.T, self.s, self.q)[0].ravel() / self.tau_s
        return gam, tau, (X[:, 0] + X[:, 1]) / self.Ap_s, X

    @cached_property
    def scan(self) -> StrainScan:
        """The bracketing grid of the path after the reversal (built on first use)."""
        return StrainScan(
            self.a0, self.s, self.q, self.tau_s, self.tol, self.integrator, self.steps
        )

    # ---- safeguarded Newton on the strain -----------------------------------------------------
    def _probe(self, a_from, h):
        """State ``h`` past ``a_from`` and ``[tau_cr, g, g2, g3]`` there (one CasADi call)."""
        v = np.array(
            strain.probe_function(self.tol, self.integrator, self.steps)(
                a_from, [h, self.s] + self.q
            )
        ).ravel()
        if not np.all(np.isfinite(v)):
            raise SolverError(f"critical shear: non-finite state on the strain path (rg={self.rg})")
        return v[:3], v[3:]

    def _newton(self, level, k, what: str, hi=None, D_hi=None):
        """Root of the residual (the slope for ``level=None``, else ``tau_cr/tau_cr^s - level``)
        in [gam[k], gam[k+1]] (or [gam[k], hi]) by :func:`.strain_roots.newton_roots`.
        Returns ``(gamma, state, D)``."""
        gam, X, D = self.scan.gamma, self.scan.states, self.scan.derivs
        if hi is None:
            hi, D_hi = gam[k + 1], D[k + 1]
        g, a, Dg = newton_roots(
            np.array(self.q, float)[:, None], self.tol, np.array([gam[k]]), np.array([hi]),
            X[k][:, None], D[k][:, None], np.asarray(D_hi, float)[:, None],
            np.array([np.nan if level is None else level]), np.array([self.tau_s]),
            f"{what} (rg={self.rg})", self.s, self.integrator, self.steps,
        )  # fmt: skip
        return float(g[0]), a[:, 0], Dg[:, 0]

    # ---- public answers ---------------------------------------------------------------------
    @property
    def flat(self) -> bool:
        """Is the curve flat in double precision (:func:`is_flat`)? Then no extremum can be
        located: the slopes are round-off."""
        return is_flat(self.rg, self.coupling)

    def extrema(self, method: str = "newton", minimum: bool = True) -> dict:
        """First maximum of ``tau_cr/tau_cr^s`` after the reversal and the minimum after it.

        ``gamma_at_max = 0`` when tau_cr only falls after the reversal (then the maximum is the
        jump ``tau_cr_0_ratio``). The relaxation is a damped oscillation, so the first maximum
        is the largest. ``minimum=False`` skips the minimum (its values are then None). A flat
        curve (:attr:`flat`) has both extrema at the reversal, equal to the jump.
        """
        if self.flat:
            r0 = float(self.scan.ratio[0])
            return {"tau_cr_0_ratio": r0, "gamma_at_max": 0.0, "tau_cr_max_ratio": r0,
                    "gamma_at_min": 0.0 if minimum else None,
                    "tau_cr_min_ratio": r0 if minimum else None}  # fmt: skip
        k_max = self.scan.bracket_max()
        out = {"tau_cr_0_ratio": float(self.scan.ratio[0])}
        g_max, _, D_max = self._maximum(method)
        out["gamma_at_max"], out["tau_cr_max_ratio"] = float(g_max), float(D_max[0]) / self.tau_s
        out["gamma_at_min"] = out["tau_cr_min_ratio"] = None
        if minimum:
            g_min, _, D_min = self._newton(None, self.scan.bracket_min(k_max), "tau_cr^min")
            out["gamma_at_min"] = float(g_min)
            out["tau_cr_min_ratio"] = float(D_min[0]) / self.tau_s
        return out

    def _maximum(self, method: str = "newton"):
        """``(gamma, state, D)`` at the first maximum of tau_cr (cached per method)."""
        if method in self._max_cache:
            return self._max_cache[method]
        k_max = None if self.flat else self.scan.bracket_max()
        if k_max is None:
            res = (0.0, self.a0, self.scan.derivs[0])
        elif method == "nlp":
            from jamctl.solvers.critical_nlp import nlp_maximum

            res = nlp_maximum(self, k_max)
        elif method == "newton":
            res = self._newton(None, k_max, "tau_cr^max")
        else:
            raise ValueError(f"method {method!r}; allowed: newton, nlp")
        self._max_cache[method] = res
        return res

    def gamma_cr(self, level: float):
        """First strain at which ``tau_cr/tau_cr^s`` reaches ``level``: 0.0 if at once (the
        reversal jump already exceeds it), None if never (``level`` above the first maximum,
        the largest)."""
        tau = self.scan.ratio
        if tau[0] >= level:
            return 0.0
        if self.flat:
            return None
        k_max = self.scan.bracket_max()
        last = len(tau) - 1 if k_max is None else k_max + 1
        idx = np.nonzero(tau[: last + 1] >= level)[0]
        if not len(idx):
            if k_max is None:
                return None
            g_max, a_max, D_max = self._maximum()
            if D_max[0] / self.tau_s < level:
                return None
            # reached between the grid point before the maximum and the maximum itself
            g = self._newton(level, k_max, "gamma_cr", g_max, D_max)[0]
            return float(g)
        return float(self._newton(level, int(idx[0]) - 1, "gamma_cr")[0])

    def critical(self, levels=(), method: str = "newton") -> dict:
        """:meth:`extrema` plus ``gamma_cr`` for each level."""
        out = self.extrema(method)
        out["gamma_cr"] = {lv: self.gamma_cr(lv) for lv in levels}
        return out

    def fold_max(self, gamma_guess: float):
        """Warm-started fold solve: ``g(gamma) = 0`` by Newton from ``gamma_guess`` (e.g. the
        maximum of a neighbouring shape), integrating from the start state each iterate.

        Returns ``(gamma_at_max, tau_cr_max_ratio)`` or None when Newton leaves the branch (no
        interior maximum, or a minimum found): the caller then brackets afresh.
        """
        g = float(gamma_guess)
        if g <= 0:
            return None
        for _ in range(30):
            a, D = self._probe(self.a0, g)
            r, dr = D[1], D[2]
            if dr >= 0:
                return None
            step = -r / dr
            g_new = g + step
            if g_new <= 0:
                return None
            if abs(step) <= 1e-2 * np.sqrt(self.tol) * max(1.0, g_new):
                return g_new, float(D[0]) / self.tau_s
            g = g_new
        return None
