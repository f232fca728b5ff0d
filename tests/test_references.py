"""Committed reference outputs (``tests/data/reference``): today's outputs match them within the
tolerance of the solver that produced them, and the references themselves agree with an
independent NumPy/SciPy implementation of the model (``jamctl.bench.baselines``, no CasADi).

Why not bit for bit: the references were written on one machine; another CPU, libm or BLAS build
rounds differently, and an adaptive integrator turns round-off into differences of the order of
its tolerance (seen: ``t_at_margin`` 713.197729505512 against 713.1977293522878, 2e-10 relative).
Bit-for-bit checks are kept to two runs on one machine (tests/test_diskcache.py: cache on, off,
cold and warm; tests/test_api.py: CLI against API).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from jamctl.bench import baselines as b

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"
REFERENCE = Path(__file__).parent / "data" / "reference"

#: Comparison tolerance per unit of the producing solver's relative tolerance. IDAS (and CVODES)
#: control the local error per step; the global error of an output is bounded by a modest
#: multiple of the tolerance, and two correct runs differ by at most twice that. 100 leaves room
#: for the jam-time quantities, whose error is the margin's (~2 reltol) over its slope.
PER_TOL = 100.0
#: Fields left out (wall times vary) and fields sampled on the output grid (``output_dt``: a
#: round-off change may move them by one grid step).
WALL = {"wall_s"}
ON_GRID = {"t_recover"}
#: Case fields added after the references were written, and their value on the bundled scenes
#: (no IDAS call of theirs fails and is integrated again).
ADDED = {"solver_retries": None}


def _compare(new, ref, rel: float, grid: float, path: str = "") -> None:
    """``new`` equals ``ref`` in structure, text and flags; numbers within ``rel`` (relative to
    max(1, |ref|)); grid-sampled times within one grid step."""
    if isinstance(ref, dict):
        keys = set(ref) - WALL
        added = {k for k in ADDED if k in new and k not in ref}
        assert set(new) - WALL - added == keys, path
        assert all(new[k] == ADDED[k] for k in added), (path, {k: new[k] for k in added})
        for k in keys:
            _compare(new[k], ref[k], rel, grid, f"{path}.{k}")
    elif isinstance(ref, list):
        assert isinstance(new, list) and len(new) == len(ref), path
        for i, (x, y) in enumerate(zip(new, ref)):
            _compare(x, y, rel, grid, f"{path}[{i}]")
    elif isinstance(ref, float) and not isinstance(new, bool) and isinstance(new, (int, float)):
        tol = grid if path.rsplit(".", 1)[-1] in ON_GRID else rel * max(1.0, abs(ref))
        assert abs(new - ref) <= tol, (path, new, ref, tol)
    else:
        assert new == ref, (path, new, ref)


def _reference(name: str):
    return json.loads((REFERENCE / f"{name}.json").read_text())


@pytest.mark.parametrize(
    "scene, ref, extra",
    [
        ("fig4_double_reversal", "fig4_double_reversal", []),
        ("fig5_no_jam", "fig5_no_jam", []),
        ("layered_disordered_band", "layered_band_16", ["--set", "cells=16"]),
    ],
)
def test_cli_outputs_match_references(tmp_path, scene, ref, extra):
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "jamctl", "run", str(PROBLEMS / f"{scene}.toml"), "--out",
           str(out), "--quiet", *extra]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    new = json.loads((out / "summary.json").read_text())
    old = _reference(ref)
    new = {k: v for k, v in new.items() if k in old}  # fields added since: checked elsewhere
    solver = old["solver"]
    _compare(new, old, PER_TOL * solver["reltol"], solver["output_dt"])


def test_critical_json_matches_reference():
    cmd = [sys.executable, "-m", "jamctl", "critical", "--rg", "0.6,-0.5", "--levels",
           "1.1,1.13", "--json"]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    new = [{k: v for k, v in rec.items() if k != "provenance"} for rec in json.loads(r.stdout)]
    _compare(new, _reference("critical_0.6_-0.5"), PER_TOL * 1e-12, 0.0)  # --tol default 1e-12


# ----------------------------------------------------------------------------------------------
# the references against the independent NumPy/SciPy model
# ----------------------------------------------------------------------------------------------
def _strain_path(rg: float, mu_s: float = 0.38, coupling: bool = True):
    """Steady state, tau_cr^s and the dense reversal path tau_cr/tau_cr^s(gamma), SciPy only."""
    lam, psi, eta = (float(x) for x in b.shape_functions(rg))
    a0 = b.steady_state(rg, -1.0)
    tau_s = b.critical_shear(a0, -1.0, eta, mu_s, coupling)
    sol = solve_ivp(lambda g, y: b.strain_rate(y, 1.0, lam, psi), (0, 20), a0, method="DOP853",
                    rtol=1e-13, atol=1e-15, dense_output=True)  # fmt: skip
    ratio = lambda g: b.critical_shear(sol.sol(g).T, 1.0, eta, mu_s, coupling) / tau_s  # noqa: E731
    return a0, tau_s, eta, ratio


@pytest.mark.parametrize("name", ["fig4_double_reversal", "fig5_no_jam"])
def test_homogeneous_references_against_scipy(name):
    """tau_cr^s, the steady state, gamma_cr, the strain and time at the jam margin of every held
    reversal, against SciPy (DOP853 / LSODA at rtol 1e-12..1e-13)."""
    ref = _reference(name)
    P = ref["parameters"]
    rg, margin = P["rg"], ref["solver"]["jam_margin"]
    a0, tau_s, eta, ratio = _strain_path(rg, P["mu_s"], P["normal_stress_coupling"])
    assert ref["tau_cr_s"] == pytest.approx(tau_s, rel=1e-10)
    np.testing.assert_allclose(ref["steady_state"]["A_xx_A_yy_A_xy"], a0, atol=1e-10)
    held = [c for c in ref["cases"] if c["held"] and c["held"]["jams"]]
    assert held, "the reference has a jamming case to check"
    for c in held:
        lv, h = c["tau_b_ratio"], c["held"]
        g_cr = brentq(lambda g: ratio(g) - lv, 0.0, 1.4, xtol=1e-15)
        g_m = brentq(lambda g: lv / ratio(g) - 1 - margin, 0.0, g_cr, xtol=1e-15)
        # strain space at strain_tol 1e-12: agreement to ~1e-11 measured
        assert h["gamma_cr"] == pytest.approx(g_cr, rel=1e-9)
        assert h["gamma_at_margin"] == pytest.approx(g_m, rel=1e-9)
        L = b.LayerODE(1, rg, lv * tau_s, 1.0, P["mu_s"], P["mu_1"], P["beta"], P["H_over_d"],
                       0.0, P["normal_stress_coupling"])  # fmt: skip

        def rhs(_, y, L=L):
            return np.r_[L(0.0, y[:3]), L.rates(y[:3].reshape(1, 3))[0]]

        def at_margin(_, y, lv=lv):
            return lv * tau_s / b.critical_shear(y[:3], 1.0, eta, P["mu_s"], True) - 1 - margin

        at_margin.terminal = True
        sol = solve_ivp(rhs, (0, h["until"]), np.r_[a0, 0.0], method="LSODA", rtol=1e-12,
                        atol=1e-14, events=at_margin)  # fmt: skip
        # the time at the margin is the margin's error (~2 reltol) over its slope: 1e-7 measured
        assert h["t_at_margin"] == pytest.approx(sol.t_events[0][0], rel=PER_TOL * 1e-8)


def test_critical_reference_against_scipy():
    for rec in _reference("critical_0.6_-0.5"):
        _, _, _, ratio = _strain_path(rec["rg"])
        g = np.linspace(0, 20, 20001)
        r = ratio(g)
        k = int(np.argmax(r))
        assert rec["tau_cr_max_ratio"] == pytest.approx(r[k], rel=1e-8)  # grid max: O(dg^2)
        assert abs(rec["gamma_at_max"] - g[k]) <= 2e-3
        for lv, g_ref in rec["gamma_cr"].items():
            if g_ref is None:
                assert float(lv) > r.max()
                continue
            j = int(np.argmax(r >= float(lv)))
            g_cr = brentq(lambda x, lv=lv: ratio(x) - float(lv), g[j - 1], g[j], xtol=1e-15)
            assert g_ref == pytest.approx(g_cr, rel=1e-9)


def test_layered_reference_against_scipy():
    """The 16-cell band: every cell's rate from SciPy BDF on the method-of-lines ODE (closed-form
    algebraic variables), sampled on the reference's output grid."""
    ref = _reference("layered_band_16")
    P, S, I = ref["parameters"], ref["solver"], {"width": 0.25, "disorder": 0.3}
    N, rg = P["cells"], P["rg"]
    a0, tau_s, _, _ = _strain_path(rg)
    y = -1.0 + (np.arange(N) + 0.5) * 2.0 / N
    d = I["disorder"] * np.exp(-((y / I["width"]) ** 2))
    A0 = (1 - d)[:, None] * a0 + d[:, None] * np.array([1 / 3, 1 / 3, 0.0])
    (case,) = ref["cases"]
    L = b.LayerODE(N, rg, case["tau_b_ratio"] * tau_s, 1.0, P["mu_s"], P["mu_1"], P["beta"],
                   P["H_over_d"], P["alpha"], P["normal_stress_coupling"])  # fmt: skip
    t = np.arange(0.0, 1500.0 + 1e-9, S["output_dt"])
    sol = solve_ivp(L, (0, t[-1]), A0.ravel(), method="BDF", rtol=1e-10, atol=1e-12, t_eval=t,
                    jac_sparsity=L.jac_sparsity())  # fmt: skip
    rate = np.array([L.rates(sol.y[:, k].reshape(N, 3)).mean() for k in range(len(t))])
    steady = L.rates(np.tile(b.steady_state(rg, 1.0), (N, 1))).mean()
    assert case["steady_shear_rate"] == pytest.approx(steady, rel=1e-7)
    assert case["min_shear_rate"] == pytest.approx(rate.min(), rel=1e-5)
    assert case["final_shear_rate"] == pytest.approx(rate[-1], rel=1e-5)
