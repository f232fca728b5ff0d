"""Critical shear in strain space: roots and NLP against a second method, limits, sweeps, CLI."""

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import PROBLEMS
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from jamctl.bench.critical import _rate, _shape, _tau
from jamctl.model import strain
from jamctl.solvers.critical import Reversal
from jamctl.solvers.phase import Settings, boundary_chunk, preshear_chunk
from jamctl.solvers.sweep import ExecutorError, run_sweep


def dense_reference(rg, levels, coupling=True, mu_s=0.38):
    """Second method: independent NumPy model, dense DOP853 output, bracketing with brentq."""
    lam, psi, eta = _shape(rg)
    c = 1.0 if coupling else 0.0
    a_s = strain.steady_state(rg, -1.0)
    tau_s = _tau(a_s, -1.0, eta, mu_s, c)
    sol = solve_ivp(
        lambda g, y: _rate(y, 1.0, lam, psi),
        (0, 12),
        a_s,
        method="DOP853",
        rtol=1e-13,
        atol=1e-15,
        dense_output=True,
    )
    f = lambda g: _tau(sol.sol(g), 1.0, eta, mu_s, c) / tau_s
    df = lambda g: (f(g + 1e-5) - f(g - 1e-5)) / 2e-5
    grid = np.linspace(1e-4, 12, 2401)
    d = np.array([df(g) for g in grid])
    k = np.nonzero(d <= 0)[0][0]
    g_max = brentq(df, grid[k - 1], grid[k], xtol=1e-13)
    v = np.array([f(g) for g in np.r_[0.0, grid]])
    grid = np.r_[0.0, grid]
    gcr = {}
    for lv in levels:
        idx = np.nonzero(v >= lv)[0]
        if len(idx) and idx[0] == 0:
            gcr[lv] = 0.0  # the reversal's pressure jump already reaches the level
            continue
        gcr[lv] = (
            None
            if not len(idx)
            else brentq(lambda g: f(g) - lv, grid[idx[0] - 1], grid[idx[0]], xtol=1e-14)
        )
    return {"gamma_at_max": g_max, "tau_cr_max_ratio": f(g_max), "gamma_cr": gcr}


@pytest.mark.parametrize("rg", [-0.8, -0.5, 0.4, 0.6, 0.9])
@pytest.mark.parametrize("coupling", [True, False])
def test_root_finder_and_nlp_against_dense_bracketing(rg, coupling):
    levels = (1.05, 1.1)
    ref = dense_reference(rg, levels, coupling)
    R = Reversal(rg, coupling=coupling)
    c = R.critical(levels)
    assert c["tau_cr_max_ratio"] == pytest.approx(ref["tau_cr_max_ratio"], rel=1e-11)
    assert c["gamma_at_max"] == pytest.approx(ref["gamma_at_max"], rel=1e-7)  # FD-limited ref
    for lv in levels:
        if ref["gamma_cr"][lv] is None:
            assert c["gamma_cr"][lv] is None
        else:
            assert c["gamma_cr"][lv] == pytest.approx(ref["gamma_cr"][lv], rel=1e-9)
    nlp = Reversal(rg, coupling=coupling).extrema(method="nlp")
    assert nlp["gamma_at_max"] == pytest.approx(c["gamma_at_max"], rel=1e-8)
    assert nlp["tau_cr_max_ratio"] == pytest.approx(c["tau_cr_max_ratio"], rel=1e-13)
    assert c["tau_cr_min_ratio"] < 1.0 < c["tau_cr_max_ratio"]
    assert c["gamma_at_min"] > c["gamma_at_max"]


def test_tolerance_1e_10_relative_is_reached():
    ref = Reversal(0.6, tol=1e-14).critical((1.1, 1.13))
    got = Reversal(0.6, tol=1e-11).critical((1.1, 1.13))
    for k in ("tau_cr_max_ratio", "gamma_at_max", "tau_cr_min_ratio", "gamma_at_min"):
        assert got[k] == pytest.approx(ref[k], rel=1e-10), k
    for lv in (1.1, 1.13):
        assert got["gamma_cr"][lv] == pytest.approx(ref["gamma_cr"][lv], rel=1e-10)


@pytest.mark.parametrize("coupling", [True, False])
def test_rg_zero_has_no_hardening(coupling):
    R = Reversal(0.0, coupling=coupling)
    gam, tau, Ap, X = R.curves(10.0, 100)
    assert np.max(np.abs(tau - 1)) < 1e-13 and np.max(np.abs(Ap - 1)) < 1e-13
    np.testing.assert_allclose(X, np.tile([1 / 3, 1 / 3, 0.0], (len(X), 1)), atol=1e-14)
    c = Reversal(0.0, coupling=coupling).critical((1.001,))
    assert c["tau_cr_max_ratio"] == pytest.approx(1.0, abs=1e-13)
    assert c["gamma_cr"][1.001] is None


@pytest.mark.parametrize("rg", [-1e-6, 1e-6, -0.99, 0.99])
@pytest.mark.parametrize("coupling", [True, False])
def test_small_and_extreme_shapes(rg, coupling):
    R = Reversal(rg, coupling=coupling)
    c = R.critical((1.1,))
    assert np.isfinite(c["tau_cr_max_ratio"])
    assert np.all(strain.stability(R.a_steady, rg, -1.0).real < 0)
    if abs(rg) < 1e-3:
        assert abs(c["tau_cr_max_ratio"] - 1) < 1e-4 and c["gamma_cr"][1.1] is None
    else:
        assert c["tau_cr_max_ratio"] > 1.1


def test_oblate_steady_state_is_the_mirror_of_prolate():
    """lambda is odd in rg: oblate grains (normals) order along y where rods order along x."""
    a_p, a_o = strain.steady_state(0.5), strain.steady_state(-0.5)
    assert a_o[1] == pytest.approx(a_p[0], rel=1e-10) and a_o[0] == pytest.approx(a_p[1], rel=1e-10)
    assert a_o[2] == pytest.approx(-a_p[2], rel=1e-10)


def test_continuation_boundary_matches_pointwise_solves():
    st = Settings()
    rgs = np.linspace(0.1, 0.9, 17)
    res = boundary_chunk([(float(r), [1.1], st) for r in rgs])
    assert sum(r["solve"] == "continuation" for r in res) >= 15
    for r in res:
        ex = Reversal(r["rg"]).extrema(minimum=False)
        assert r["tau_cr_max_ratio"] == pytest.approx(ex["tau_cr_max_ratio"], rel=1e-10)
        assert r["gamma_at_max"] == pytest.approx(ex["gamma_at_max"], rel=1e-9)


def _items():
    st = Settings()
    return [(float(g), float(r), st) for g in (0.5, 2.0) for r in (0.3, 0.6, 0.8)]


def test_executors_give_identical_results():
    serial = run_sweep(preshear_chunk, _items(), "serial", chunk=2, quiet=True)
    procs = run_sweep(preshear_chunk, _items(), "processes", workers=2, chunk=2, quiet=True)
    assert serial == procs


def _worker_dies(chunk):
    import os

    os._exit(3)  # as a worker killed by the system


def test_a_worker_process_that_dies_is_an_executor_error():
    """A dead worker (killed, out of memory, or a main module it cannot import again, as a
    script read from stdin) was concurrent.futures' BrokenProcessPool, not a jamctl error."""
    with pytest.raises(ExecutorError, match=r"^phase: --executor processes: a worker process "
                       "ended abruptly .*; allowed: a script run from a file, or --executor "
                       "serial$"):  # fmt: skip
        run_sweep(_worker_dies, _items(), "processes", workers=2, chunk=2, label="phase",
                  quiet=True)  # fmt: skip


def test_a_dask_worker_that_dies_is_an_executor_error():
    """Dask retries a chunk whose worker died, then raises KilledWorker; and while its nanny
    restarts a worker, the worker has no pid, which the cleanup tried to kill (a TypeError that
    hid the error)."""
    dask = pytest.importorskip("dask")
    pytest.importorskip("dask.distributed")
    from jamctl import interrupt

    interrupt._kill(lambda: [None])  # no TypeError
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):  # fail at once
        with pytest.raises(ExecutorError, match=r"^--executor dask: every worker that ran a "
                           "chunk died"):  # fmt: skip
            run_sweep(_worker_dies, _items()[:2], "dask", workers=1, chunk=2, quiet=True)


def test_dask_local_cluster_on_loopback_matches_serial():
    distributed = pytest.importorskip("dask.distributed")
    serial = run_sweep(preshear_chunk, _items(), "serial", chunk=2, quiet=True)
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        remote = run_sweep(
            preshear_chunk,
            _items(),
            "dask",
            scheduler=cluster.scheduler_address,
            chunk=2,
            quiet=True,
        )
    assert remote == serial


def test_dask_missing_is_a_clear_error(monkeypatch):
    import builtins

    real = builtins.__import__

    def fake(name, *a, **k):
        if name.startswith("dask"):
            raise ImportError("no dask")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", fake)
    with pytest.raises(ExecutorError, match=r"pip install 'jamctl\[dask\]'"):
        run_sweep(preshear_chunk, _items(), "dask", quiet=True)


def jamctl(*args):
    return subprocess.run(
        [sys.executable, "-m", "jamctl.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_cli_critical_json_contract():
    r = jamctl("critical", "--rg", "0.6,-0.3,0.0", "--levels", "1.1,1.13", "--json")
    assert r.returncode == 0, r.stderr
    recs = json.loads(r.stdout)
    assert [x["rg"] for x in recs] == [0.6, -0.3, 0.0]
    for x in recs:
        assert {
            "rg",
            "tau_cr_max_ratio",
            "gamma_at_max",
            "tau_cr_min_ratio",
            "gamma_at_min",
            "gamma_cr",
            "steady_A",
            "normal_stress_coupling",
            "mu_s",
        } <= set(x)
        assert set(x["gamma_cr"]) == {"1.1", "1.13"}
        A = np.array(x["steady_A"])
        assert A.shape == (3, 3) and abs(np.trace(A) - 1) < 1e-12
    # against the one-shape path at a tight tolerance (both paths reach ~1e-11 at tol 1e-12)
    tight = Reversal(0.6, tol=1e-14).gamma_cr(1.1)
    assert recs[0]["gamma_cr"]["1.1"] == pytest.approx(tight, rel=2e-11)
    assert recs[2]["gamma_cr"]["1.1"] is None
    r = jamctl("critical", "--rg", "0.6", "--set", "normal_stress_coupling=false", "--json")
    assert json.loads(r.stdout)[0]["normal_stress_coupling"] is False
    r = jamctl("critical", "--rg", "1.5")
    assert r.returncode == 2 and "--rg" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_phase_diagram_cli_and_figs_scene(tmp_path):
    out = tmp_path / "pd"
    r = jamctl(
        "phase-diagram",
        "--points",
        "6",
        "--level-points",
        "4",
        "--gamma0-points",
        "3",
        "--out",
        out,
        "--quiet",
    )
    assert r.returncode == 0, r.stderr
    for f in (
        "phase_boundary.csv",
        "phase_map.csv",
        "preshear_threshold.csv",
        "phase_diagram.png",
        "preshear_threshold.png",
        "phase_diagram.json",
    ):
        assert (out / f).exists(), f
    out2 = tmp_path / "fig23"
    r = jamctl("run", PROBLEMS / "fig2_fig3_critical_shear.toml", "--out", out2, "--quiet")
    assert r.returncode == 0, r.stderr
    summ = json.loads((out2 / "summary.json").read_text())
    assert len(summ["letter_comparison"]) == 2
    assert (out2 / "fig2_tau_cr.png").exists() and (out2 / "fig3_A_p.png").exists()


@pytest.mark.parametrize("coupling", [True, False])
def test_batch_and_one_shape_path_against_a_tight_reference(coupling):
    """Many shapes as one computation (critical_batch: one CVODES run for all shapes) and the
    one-shape path (Reversal), both at tol 1e-12, against the one-shape path at tol 1e-14:
    ratios to 2e-11, the strains of the extrema and gamma_cr to 1e-9, the same reached/never
    pattern. (The strain of an extremum is not determined where tau_cr is flat to round-off, as
    for the near-sphere r_g = 1e-6: there it is not compared.) Edge shapes (0, oblate) go
    through the one-shape fallback."""
    from jamctl.solvers.critical import Reversal
    from jamctl.solvers.critical_batch import critical_records

    rgs = [-0.9, -0.5, 0.0, 1e-6, 0.05, 0.3, 0.6, 0.739, 0.9, 0.99]
    levels = [1.05, 1.1, 1.13, 1.3]
    batch = critical_records(rgs, levels, 0.38, coupling, 1e-12)
    for r, b in zip(rgs, batch):
        ref = Reversal(r, 0.38, coupling, tol=1e-14).critical(levels)
        one = Reversal(r, 0.38, coupling, tol=1e-12).critical(levels)
        flat = ref["tau_cr_max_ratio"] - ref["tau_cr_min_ratio"] < 1e-6
        for name, got in (("batch", b), ("one shape", one)):
            for k in ("tau_cr_max_ratio", "tau_cr_min_ratio", "tau_cr_0_ratio"):
                assert got[k] == pytest.approx(ref[k], rel=2e-11), (name, r, k)
            for k in ("gamma_at_max", "gamma_at_min"):
                assert flat or got[k] == pytest.approx(ref[k], abs=1e-9), (name, r, k)
            for lv in levels:
                x, y = ref["gamma_cr"][lv], got["gamma_cr"][lv]
                assert (x is None) == (y is None), (name, r, lv)
                if x is not None:
                    assert y == pytest.approx(x, abs=1e-9), (name, r, lv)


def test_stacked_rate_is_the_strain_rate_and_its_jacobian_block_diagonal():
    """The batch's n-shape right-hand side (Eq. 5 factors passed in, not recomputed) is h times
    the strain functions' dA/dgamma of each shape, bit for bit, and its custom block-diagonal
    Jacobian (which CVODES' functional iteration never evaluates, so nothing else would catch an
    error in it) is, block by block, h times the strain functions' dF/da, to round-off, zero
    outside the blocks, and in the parameters the central differences."""
    import casadi as ca

    rng = np.random.default_rng(3)
    n = 5
    rgs = np.array([-0.7, 0.0, 0.2, 0.6, 0.95])
    q = np.array([strain._q(r, 0.38, c) for r, c in zip(rgs, [True, False] * 3)]).T
    a = np.vstack([0.2 + 0.2 * rng.random((2, n)), 0.2 * rng.random(n) - 0.1])
    hs = np.array([[0.7, -1.0], [1.3, 1.0], [0.4, -1.0], [2.0, 1.0], [1.0, -1.0]]).T
    p = np.vstack([hs, strain._stacked_factors(q)])
    F = strain._stacked_rate(n)
    fn = strain.strain_functions("planar")
    got = np.array(F(a.ravel(order="F"), p.ravel(order="F"))).reshape(3, n, order="F")
    for i in range(n):
        want = hs[0, i] * np.array(fn.rate(a[:, i], hs[1, i], q[:, i])).ravel()
        assert np.array_equal(got[:, i], want), i
    xm, pm = ca.MX.sym("x", 3 * n), ca.MX.sym("p", 4 * n)
    custom = ca.Function("custom", [xm, pm], [ca.jacobian(F(xm, pm), xm)])
    args = (a.ravel(order="F"), p.ravel(order="F"))
    J = custom(*args)
    J = np.array(ca.densify(J))
    for i in range(n):  # each block: h times the strain functions' dF/da (their jac)
        block = hs[0, i] * np.array(fn.jac(a[:, i], hs[1, i], q[:, i]))
        rows = slice(3 * i, 3 * i + 3)
        assert np.max(np.abs(J[rows, rows] - block)) < 1e-14, i
        J[rows, rows] = 0.0
    assert not J.any()  # nothing outside the blocks
    # and in the parameters [h, s, lambda, psi] (central differences; h and s enter linearly)
    Jp = np.array(ca.densify(ca.Function("Jp", [xm, pm], [ca.jacobian(F(xm, pm), pm)])(*args)))
    pv, d = p.ravel(order="F"), 1e-6
    for k in range(4 * n):
        e = np.zeros(4 * n)
        e[k] = d
        fd = (np.array(F(args[0], pv + e)) - np.array(F(args[0], pv - e))).ravel() / (2 * d)
        assert np.allclose(Jp[:, k], fd, rtol=1e-6, atol=1e-8), k
