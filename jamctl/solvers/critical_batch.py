"""Critical shear for many shapes at once: the algorithm of :class:`~.critical.Reversal`
(bracket on a strain grid, quintic Hermite start, safeguarded Newton on exact derivatives), with
every CasADi evaluation done for all shapes in one call.

The bracketing grid integrates the strain ODEs of all shapes as one CVODES system
(:func:`jamctl.model.strain.stacked_grid`, its tolerance divided by sqrt(shapes) so that each
shape's error test is at least as strict as alone): for 200 shapes 0.012 s per chunk against
0.06 s for one CVODES run per shape, and closer to a tol-1e-14 reference (tested). The grid
carries ``[tau_cr, g]``; the full derivatives are evaluated only at the bracket ends. Newton's
iterates integrate each shape from its bracket (mapped, one CVODES run per shape). A shape the
batch cannot bracket within the scanned strain (no maximum after the reversal, or extrema
beyond it) is handed to :class:`~.critical.Reversal` unchanged.
"""

from __future__ import annotations

import numpy as np

from jamctl.errors import SolverError
from jamctl.model import admissible, strain
from jamctl.model import equations as model
from jamctl.model.columns import on_columns
from jamctl.solvers.critical import Reversal
from jamctl.solvers.strain_roots import newton_roots
from jamctl.solvers.strain_scan import CHUNK, CHUNK_POINTS

#: Chunks of strain (CHUNK each) scanned at most per shape before the per-shape fallback.
SCAN_CHUNKS = 3


def _steady_states(rgs: np.ndarray, s: float, tol: float, shape) -> np.ndarray:
    """Steady states (M, 3) by Newton continuation from isotropy in steps of at most 0.1 in r_g,
    as :func:`jamctl.model.strain.steady_state`: the steady states at r_g = +-0.1 k are
    continued once (anchors), then every shape is one Newton solve from the anchor next to it
    towards isotropy (11 CasADi calls for 200 shapes, not one chain per shape), taken to a
    residual of 1e-14; where lambda is given directly (no continuation in r_g) shape by shape,
    as there."""
    M = len(rgs)
    if shape[5] != 0.0:
        return np.array([strain.steady_state(r, s, tol=tol, shape=shape) for r in rgs])
    k = np.maximum(0, np.ceil(np.abs(rgs) / 0.1 - 1e-9).astype(int) - 1)  # |rg| - 0.1 k <= 0.1
    one = strain._steady_rootfinder(tol)
    anchor = {}  # (sign, k) -> steady state at r_g = sign 0.1 k (k = 0: the isotropic start)
    for sign in (1.0, -1.0):
        a = np.array([1 / 3, 1 / 3, 0.0])
        anchor[sign, 0] = a
        for j in range(1, int(k[np.sign(rgs) == sign].max(initial=0)) + 1):
            a = np.array(one(a, np.r_[sign * 0.1 * j, s, shape])).ravel()
            anchor[sign, j] = a
    start = np.array([anchor[1.0 if r >= 0 else -1.0, j] for r, j in zip(rgs, k)])
    # the last solve to 1e-14 (Newton converges quadratically: at most one more iteration)
    par = np.vstack([rgs, np.full(M, s), np.repeat(np.asarray(shape, float)[:, None], M, 1)])
    out = on_columns(strain._steady_rootfinder(1e-14), M, start.T, par)[0].T
    res = strain.on_shapes("rate", out.T, s, rgs, np.r_[0.0, 0.0, shape])
    bad = ~np.isfinite(res).all(axis=0) | (np.abs(res).max(axis=0) > 1e3 * tol)
    if bad.any():
        raise SolverError(f"steady state: Newton did not converge at rg={rgs[bad][0]}")
    return out


def critical_records(
    rgs, levels, mu_s: float, coupling: bool, tol: float, shape=model.DEFAULT_SHAPE
) -> list[dict]:
    """:meth:`Reversal.critical` for every shape of ``rgs`` (``method = "newton"``): a list of
    dicts with ``tau_cr_0_ratio, gamma_at_max, tau_cr_max_ratio, gamma_at_min,
    tau_cr_min_ratio, gamma_cr`` plus ``a_steady`` and ``steady_eigenvalues``. ``shape``: the
    Eq. (5) shape vector, the same for every r_g."""
    rgs = np.asarray(rgs, float)
    shape = tuple(map(float, shape))
    M, s, c = len(rgs), 1.0, 1.0 if coupling else 0.0
    rest = np.r_[mu_s, c, shape]  # q[1:]: the same for every r_g
    q = np.vstack([rgs, np.repeat(rest[:, None], M, 1)])
    a_ss = _steady_states(rgs, -s, min(tol, 1e-12), shape)
    tau_s = strain.on_shapes("tau_cr", a_ss.T, -s, rgs, rest).ravel()
    for i in np.nonzero(~(tau_s > 0))[0][:1]:
        admissible.check_critical_shear(tau_s[i], "steady critical shear tau_cr^s",
                                        strain.q_context(q[:, i]))  # fmt: skip
    # the bracketing scan, chunk by chunk (one mapped call per chunk), each shape only as far as
    # it needs: until its minimum after the first maximum is bracketed (or SCAN_CHUNKS chunks)
    K = 1 + SCAN_CHUNKS * CHUNK_POINTS
    gam = CHUNK * np.arange(K) / CHUNK_POINTS
    X, D = np.full((3, M, K), np.nan), np.full((2, M, K), np.nan)  # D: [tau_cr, g] on the grid
    X[:, :, 0] = a_ss.T

    def derivs_at(i, k):
        """[tau_cr, g, g2, g3] (4, len) at grid points ``k`` of shapes ``i`` (arrays)."""
        return strain.on_shapes("derivs", X[:, i, k], s, rgs[i], rest)

    k_max, k_min = np.full(M, -1), np.full(M, -1)
    todo = np.arange(M)
    for chunk in range(SCAN_CHUNKS):
        n = len(todo)
        if not n:
            break
        x0 = X[:, todo, chunk * CHUNK_POINTS]
        par = np.vstack([np.full(n, CHUNK), np.full(n, s), q[:, todo]])
        xf = strain.stacked_grid(x0, par, tol, CHUNK_POINTS)
        cols = slice(chunk * CHUNK_POINTS + 1, (chunk + 1) * CHUNK_POINTS + 1)
        X[:, todo, cols] = xf
        first = 0 if chunk == 0 else cols.start
        span = np.arange(first, cols.stop)
        Xs = X[:, todo][:, :, span].reshape(3, n * len(span))
        Ds = strain.on_shapes("grid_values", Xs, s, np.repeat(rgs[todo], len(span)), rest)
        if not np.isfinite(Ds).all():
            raise SolverError("critical shear: non-finite values on the strain path")
        for j in np.nonzero(~(Ds[0] > 0))[0][:1]:
            i = todo[j // len(span)]
            admissible.check_critical_shear(
                Ds[0, j],
                "critical shear after the reversal",
                strain.q_context(q[:, i]),
                gam[span[j % len(span)]],
            )
        D[:, todo[:, None], span[None, :]] = Ds.reshape(2, n, len(span))
        still = []
        for i in todo:
            G = D[1, i, : cols.stop]
            if G[0] > 0:
                idx = np.nonzero(G[1:] <= 0)[0]
                if len(idx):
                    k_max[i] = idx[0]
                    after = np.nonzero(G[k_max[i] + 2 :] >= 0)[0]
                    if len(after):
                        k_min[i] = k_max[i] + 1 + after[0]
            if G[0] > 0 and k_min[i] < 0:  # no maximum at all (G[0] <= 0): the fallback
                still.append(i)
        todo = np.array(still, dtype=int)
    tau = D[0] / tau_s[:, None]
    ok = np.nonzero((k_max >= 0) & (k_min >= 0))[0]
    nan = np.full(len(ok), np.nan)
    g_max, _, D_max = newton_roots(
        q[:, ok],
        tol,
        gam[k_max[ok]],
        gam[k_max[ok] + 1],
        X[:, ok, k_max[ok]],
        derivs_at(ok, k_max[ok]),
        derivs_at(ok, k_max[ok] + 1),
        nan,
        tau_s[ok],
        "tau_cr^max",
        stacked=M,
    )
    g_min, _, D_min = newton_roots(
        q[:, ok],
        tol,
        gam[k_min[ok]],
        gam[k_min[ok] + 1],
        X[:, ok, k_min[ok]],
        derivs_at(ok, k_min[ok]),
        derivs_at(ok, k_min[ok] + 1),
        nan,
        tau_s[ok],
        "tau_cr^min",
        stacked=M,
    )
    recs: list[dict | None] = [None] * M
    for j, i in enumerate(ok):
        recs[i] = {
            "tau_cr_0_ratio": float(tau[i, 0]),
            "gamma_at_max": float(g_max[j]),
            "tau_cr_max_ratio": float(D_max[0, j] / tau_s[i]),
            "gamma_at_min": float(g_min[j]),
            "tau_cr_min_ratio": float(D_min[0, j] / tau_s[i]),
            "gamma_cr": {},
        }
    # level crossings: the first grid point at or above the level before the maximum
    for lv in levels:
        prob_i, prob_k, prob_hi, prob_Dhi = [], [], [], []  # Dhi: None = at grid point k + 1
        for j, i in enumerate(ok):
            if tau[i, 0] >= lv:
                recs[i]["gamma_cr"][lv] = 0.0
                continue
            idx = np.nonzero(tau[i, : k_max[i] + 2] >= lv)[0]
            if len(idx):
                prob_i.append(i), prob_k.append(idx[0] - 1)
                prob_hi.append(gam[idx[0]]), prob_Dhi.append(None)
            elif recs[i]["tau_cr_max_ratio"] < lv:
                recs[i]["gamma_cr"][lv] = None
            else:  # between the grid point before the maximum and the maximum itself
                prob_i.append(i), prob_k.append(k_max[i])
                prob_hi.append(g_max[j]), prob_Dhi.append(D_max[:, j])
        if prob_i:
            pi, pk = np.array(prob_i), np.array(prob_k)
            D_hi = derivs_at(pi, pk + 1)
            for j, d in enumerate(prob_Dhi):
                if d is not None:
                    D_hi[:, j] = d
            gl, _, _ = newton_roots(
                q[:, pi],
                tol,
                gam[pk],
                np.array(prob_hi),
                X[:, pi, pk],
                derivs_at(pi, pk),
                D_hi,
                np.full(len(pi), lv),
                tau_s[pi],
                "gamma_cr",
                stacked=M,
            )
            for i, g in zip(pi, gl):
                recs[i]["gamma_cr"][lv] = float(g)
    J = strain.on_shapes("jac", a_ss.T, -s, rgs, np.r_[0.0, 0.0, shape])  # vec(dF/da) each
    eig = np.linalg.eigvals(J.T.reshape(M, 3, 3).transpose(0, 2, 1))
    for i in range(M):
        if recs[i] is None:  # outside the batch's scan: the one-shape path, unchanged
            R = Reversal(float(rgs[i]), mu_s, coupling, tol=tol, shape=shape)
            recs[i] = R.critical(levels)
        recs[i]["a_steady"] = a_ss[i]
        recs[i]["steady_eigenvalues"] = eig[i]
    return recs
