"""``jamctl bench``: what each choice of method, tolerance, grid and model level costs and buys.

Every timing is the median of repeats; every error is against a tight reference computed in the
same run. Results: ``work_precision.csv`` (one row per run), ``summary.json`` (ratios, orders,
exponents) and log-log work-precision plots.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from jamctl.bench.baselines import LayerODE, critical_shear
from jamctl.discretise.reduction import build_setup, choose
from jamctl.io.output import write_csv, write_json
from jamctl.io.progress import log
from jamctl.io.scene import load_scene
from jamctl.io.schedule import Schedule
from jamctl.io.settings import MARGIN_PER_RELTOL
from jamctl.model import strain
from jamctl.solvers.critical import Reversal
from jamctl.solvers.simulate import Simulator


def _problems() -> Path:
    """The bundled scenes (shipped in the package, so ``jamctl bench`` works from a wheel)."""
    from jamctl.io.scene import BUNDLED

    return BUNDLED


#: SciPy peers: implicit BDF (with the Jacobian sparsity), LSODA, and explicit RK (DOP853),
#: which wins where the problem is only mildly stiff.
SCIPY_METHODS = ("BDF", "LSODA", "DOP853")
#: The stress-margin tolerance of every homogeneous run of the studies (the default of reltol
#: 1e-8), fixed so that every tolerance computes the same t_jam.
BENCH_MARGIN = 1e-6

HEADER = ["study", "method", "knob", "quantity", "value", "error", "time_s"]


def timed(fn, repeats: int):
    """``(result, median seconds)`` of ``repeats`` calls."""
    ts, res = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = fn()
        ts.append(time.perf_counter() - t0)
    return res, statistics.median(ts)


def _log(quiet):
    return (lambda *a: None) if quiet else (lambda *a: log.info("  " + " ".join(map(str, a))))


# --------------------------------------------------------------------------------------------
# strain space: tau_cr^max and gamma_cr by three integrators
# --------------------------------------------------------------------------------------------
def strain_study(quick: bool, repeats: int, log) -> list[list]:
    rows = []
    ref = Reversal(0.6, tol=1e-14).critical((1.1,))
    runs = [
        ("cvodes", t, 0)
        for t in (
            [1e-4, 1e-8, 1e-12]
            if quick
            else [1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11, 1e-12]
        )
    ]
    runs += [("rk", strain.DEFAULT_TOL, k) for k in ([1, 4] if quick else [1, 2, 4, 8, 16])]
    runs += [("collocation", strain.DEFAULT_TOL, k) for k in ([1, 2] if quick else [1, 2, 4])]
    for method, tol, steps in runs:
        c, t = timed(
            lambda: Reversal(0.6, tol=tol, integrator=method, steps=steps).critical((1.1,)), repeats
        )
        knob = tol if method == "cvodes" else steps
        rows.append(
            [
                "strain",
                method,
                knob,
                "tau_cr_max_ratio",
                c["tau_cr_max_ratio"],
                abs(c["tau_cr_max_ratio"] - ref["tau_cr_max_ratio"]),
                t,
            ]
        )
        rows.append(
            [
                "strain",
                method,
                knob,
                "gamma_cr_1.1",
                c["gamma_cr"][1.1],
                abs(c["gamma_cr"][1.1] - ref["gamma_cr"][1.1]),
                t,
            ]
        )
        log(f"strain {method} {knob}: err tau_max {rows[-2][5]:.1e}, {t * 1e3:.1f} ms")
    return rows


# --------------------------------------------------------------------------------------------
# homogeneous time DAE: t_jam, gamma_jam, recovery
# --------------------------------------------------------------------------------------------
def _fig4_setup(reltol, cells=1, model="homogeneous", output_dt=1.0):
    scene = load_scene(
        _problems() / "fig4_double_reversal.toml",
        [
            ("reltol", reltol),
            ("abstol", reltol * 1e-2),
            ("output_dt", output_dt),
            ("cells", max(cells, 1)),
            ("jam_margin", max(BENCH_MARGIN, MARGIN_PER_RELTOL * reltol)),
        ],
    )
    choice = choose(scene, model)
    # one criterion at every tolerance (the default margin follows reltol): the errors are of
    # the same quantity
    return scene, replace(build_setup(scene, choice, -1.1), jam_margin=BENCH_MARGIN)


def _sim_fig4(setup, t_end):
    """Simulate the 1.1 case of Fig. 4 and summarise it (t_jam, gamma_jam, recovery, ...)."""
    from jamctl.solvers.summary import case_summary, derived

    sch = Schedule.reversals(1.1, [0.0, 900.0] if t_end > 900 else [0.0], t_end)
    tr = Simulator(setup).run(sch)
    d = derived(setup, tr, sch)
    return case_summary(setup, tr, sch, d, "1.1", 0.0)


def _scipy_jam(method, rtol, setup):
    """t_jam and gamma_jam of the 1.1 case with solve_ivp on the ODE form (terminal event)."""
    L = LayerODE(
        1,
        setup.rg,
        1.1 * setup.tau_scale,
        1.0,
        setup.mu_s,
        setup.mu_1,
        setup.beta,
        setup.H_over_d,
        setup.alpha,
        setup.coupling,
    )
    eps, tau = setup.jam_margin, 1.1 * setup.tau_scale

    def rhs(t, y):
        return np.r_[L(t, y[:3]), L.rates(y[:3].reshape(1, 3))[0]]

    def ev(t, y):  # the stress margin reaches the tolerance
        return tau / critical_shear(y[:3], 1.0, L.eta[0], setup.mu_s, setup.coupling) - 1 - eps

    ev.terminal = True
    sol = solve_ivp(
        rhs,
        (0, 900),
        np.r_[setup.a0[0], 0.0],
        method=method,
        rtol=rtol,
        atol=rtol * 1e-2,
        events=ev,
    )
    return sol.t_events[0][0], sol.y_events[0][0][3]


def homogeneous_study(quick: bool, repeats: int, log) -> list[list]:
    rows = []
    t_end = 2500.0
    ref = _sim_fig4(_fig4_setup(1e-12)[1], t_end)
    for rt in (
        [1e-4, 1e-7, 1e-10] if quick else [1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11]
    ):
        setup = _fig4_setup(rt)[1]  # the problem: untimed, as for SciPy below
        s, t = timed(lambda: _sim_fig4(setup, t_end), repeats)
        for q in ("t_jam", "gamma_jam", "t_recover"):
            err = abs(s[q] - ref[q]) if s[q] is not None and ref[q] is not None else np.nan
            rows.append(["homogeneous", "idas", rt, q, s[q], err, t])
        log(f"homogeneous idas {rt:g}: err t_jam {rows[-3][5]:.1e}, {t:.3f} s")
    _, setup = _fig4_setup(1e-8)
    for method in SCIPY_METHODS:
        for rt in [1e-4, 1e-7, 1e-10] if quick else [1e-4, 1e-6, 1e-8, 1e-10]:
            (tj, gj), t = timed(lambda: _scipy_jam(method, rt, setup), repeats)
            rows.append(
                ["homogeneous", f"scipy-{method}", rt, "t_jam", tj, abs(tj - ref["t_jam"]), t]
            )
            rows.append(
                [
                    "homogeneous",
                    f"scipy-{method}",
                    rt,
                    "gamma_jam",
                    gj,
                    abs(gj - ref["gamma_jam"]),
                    t,
                ]
            )
            log(
                f"homogeneous scipy {method} {rt:g}: err t_jam {rows[-2][5]:.1e}, {t:.3f} s "
                "(first segment only)"
            )
    # IDAS on the same first segment as the SciPy runs: with the 1-t_hat output grid used above
    # (every output point makes IDAS stop) and with outputs every 20 t_hat (only the event
    # matters here, as for solve_ivp without t_eval)
    for odt, name in ((1.0, "idas-first-segment"), (20.0, "idas-first-segment-dt20")):
        for rt in [1e-4, 1e-7, 1e-10] if quick else [1e-4, 1e-6, 1e-8, 1e-10]:
            setup = _fig4_setup(rt, output_dt=odt)[1]
            s, t = timed(lambda: _sim_fig4(setup, 899.0), repeats)
            rows.append(
                ["homogeneous", name, rt, "t_jam", s["t_jam"], abs(s["t_jam"] - ref["t_jam"]), t]
            )
    return rows


# --------------------------------------------------------------------------------------------
# layered DAE: grid convergence, cost against N, SciPy at N = 64, 256
# --------------------------------------------------------------------------------------------
T_LAYER = 200.0


def _layer_setup(cells, reltol):
    scene = load_scene(
        _problems() / "layered_disordered_band.toml",
        [
            ("cells", cells),
            ("reltol", reltol),
            ("abstol", reltol * 1e-2),
            ("output_dt", T_LAYER),
            (
                "jam_margin",
                max(BENCH_MARGIN, MARGIN_PER_RELTOL * reltol),
            ),  # no cell jams at this level
        ],
    )
    return build_setup(scene, choose(scene), -1.3)


def _layer_idas(setup):
    """jamctl's whole simulation of the band scene to T_LAYER (strain, cell orientations)."""
    tr = Simulator(setup).run(Schedule.reversals(1.3, [0.0], T_LAYER))
    x = np.asarray(tr.x[-1])
    return x[-1], x[:-1].reshape(setup.cells, 3)


def _layer_scipy(setup, method, rtol):
    """The same problem (same cells, r_g, initial A) by ``solve_ivp`` on baselines.LayerODE."""
    L = LayerODE(
        setup.cells,
        setup.rg,
        1.3 * setup.tau_scale,
        1.0,
        setup.mu_s,
        setup.mu_1,
        setup.beta,
        setup.H_over_d,
        setup.alpha,
        setup.coupling,
    )
    kw = {"jac_sparsity": L.jac_sparsity()} if method == "BDF" else {}
    sol = solve_ivp(
        L,
        (0, T_LAYER),
        setup.a0.ravel(),
        method=method,
        rtol=rtol,
        atol=rtol * 1e-2,
        t_eval=[T_LAYER],
        **kw,
    )
    if not sol.success:
        raise RuntimeError(f"solve_ivp {method}: {sol.message}")
    return sol.y[:, -1].reshape(setup.cells, 3)


def layered_study(quick: bool, repeats: int, log) -> tuple[list[list], dict]:
    rows, info = [], {}
    Ns = [8, 16, 32, 64, 128] if quick else [8, 16, 32, 64, 128, 256, 512, 1024]
    vals, times = {}, {}
    for N in Ns:
        setup = _layer_setup(N, 1e-10)  # the problem, shared by all methods: untimed
        _layer_idas(setup)  # warm-up: symbolic build and integrator construction untimed
        (g, a), t = timed(lambda: _layer_idas(setup), 1 if N >= 512 else repeats)
        vals[N], times[N] = (g, float(np.mean(a[:, 0] + a[:, 1]))), t
        log(f"layered idas N={N}: gamma {g:.10f}, {t:.3f} s")
    for _k, N in enumerate(Ns[:-1]):
        for qi, q in enumerate(("gamma", "mean_A_p")):
            err = abs(vals[N][qi] - vals[Ns[-1]][qi])
            rows.append(["layered-grid", "idas", N, q, vals[N][qi], err, times[N]])
    diffs = [abs(vals[Ns[i]][0] - vals[Ns[i + 1]][0]) for i in range(len(Ns) - 1)]
    info["observed_order_gamma"] = [
        float(np.log2(diffs[i] / diffs[i + 1])) for i in range(len(diffs) - 1)
    ]
    fitN = [N for N in Ns if 32 <= N <= 512]
    info["cost_exponent_32_512"] = float(
        np.polyfit(np.log(fitN), np.log([times[N] for N in fitN]), 1)[0]
    )
    info["cost_by_cells"] = {str(N): times[N] for N in Ns}
    info["cost_note"] = (
        "median wall time of one run to t_hat = 200 after a warm-up (symbolic "
        "build and integrator construction excluded)"
    )
    # tolerance sweep and SciPy baselines at fixed N (error: same N, tight IDAS reference)
    for N in [64] if quick else [64, 256]:
        g_ref, a_ref = _layer_idas(_layer_setup(N, 1e-12))
        tols = [1e-4, 1e-6, 1e-8] if quick else [1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9]
        setups = {rt: _layer_setup(N, rt) for rt in tols}  # same cells, r_g, A0; own reltol
        for rt in tols:
            _layer_idas(setups[rt])  # warm-up (integrator per tolerance)
        for rt in tols:
            (g, a), t = timed(lambda: _layer_idas(setups[rt]), repeats)
            rows.append(
                [
                    "layered-tol",
                    f"idas-N{N}",
                    rt,
                    "A_field",
                    0.0,
                    float(np.max(np.abs(a - a_ref))),
                    t,
                ]
            )
        for method in SCIPY_METHODS:
            for rt in [1e-4, 1e-6] if quick else [1e-4, 1e-5, 1e-6, 1e-7, 1e-8]:
                a, t = timed(
                    lambda: _layer_scipy(setups[tols[0]], method, rt),  # rt is SciPy's
                    1 if N >= 256 and method != "BDF" else repeats,
                )
                rows.append(
                    [
                        "layered-tol",
                        f"scipy-{method}-N{N}",
                        rt,
                        "A_field",
                        0.0,
                        float(np.max(np.abs(a - a_ref))),
                        t,
                    ]
                )
                log(f"layered scipy {method} N={N} {rt:g}: err {rows[-1][5]:.1e}, {t:.2f} s")
    return rows, info


# --------------------------------------------------------------------------------------------
# model level: the same gamma_jam from the strain ODE, the homogeneous DAE, the layered DAE
# --------------------------------------------------------------------------------------------
def _gamma_jam_strain(setup, tol):
    """gamma_jam from the strain model alone: the first strain at which the stress margin
    reaches the tolerance, tau_cr = |tau_b|/(1 + eps) (Newton on the strain path)."""
    R = Reversal(float(setup.rg[0]), setup.mu_s, setup.coupling, tol=tol)
    return R.gamma_cr(1.1 * setup.tau_scale / R.tau_s / (1 + setup.jam_margin))


def model_level_study(repeats: int, log) -> list[list]:
    rows = []
    _, setup = _fig4_setup(1e-8)
    ref = _gamma_jam_strain(setup, 1e-14)
    g, t = timed(lambda: _gamma_jam_strain(setup, 1e-12), repeats)
    rows.append(["model-level", "strain-ODE", 1e-12, "gamma_jam", g, abs(g - ref), t])
    for cells, model in ((1, "homogeneous"), (8, "layered")):
        setup = _fig4_setup(1e-10, cells, model)[1]
        s, t = timed(lambda: _sim_fig4(setup, 899.0), repeats)
        rows.append(
            [
                "model-level",
                f"{model}-DAE-N{cells}",
                1e-10,
                "gamma_jam",
                s["gamma_jam"],
                abs(s["gamma_jam"] - ref),
                t,
            ]
        )
    for r in rows:
        log(f"model level {r[1]}: gamma_jam err {r[5]:.1e}, {r[6]:.3f} s")
    return rows


# --------------------------------------------------------------------------------------------
def _ratio_at_equal_error(rows, fast, slow, study, quantity):
    """Median over fast's error levels of time_slow/time_fast, slow interpolated in log-log."""

    def curve(m):
        pts = sorted(
            (r[5], r[6])
            for r in rows
            if r[0] == study and r[1] == m and r[3] == quantity and np.isfinite(r[5]) and r[5] > 0
        )
        return np.array(pts)

    F, S = curve(fast), curve(slow)
    if len(F) < 1 or len(S) < 2:
        return None
    S = S[np.argsort(S[:, 0])]
    lo, hi = S[0, 0], S[-1, 0]
    ratios = [
        np.exp(np.interp(np.log(e), np.log(S[:, 0]), np.log(S[:, 1]))) / t
        for e, t in F
        if lo <= e <= hi
    ]
    return float(np.median(ratios)) if ratios else None


def _method_words(m: str) -> str:
    """A study's method name in words (legends)."""
    cells = m.rsplit("-N", 1)[1] if "-N" in m else None
    base = m.rsplit("-N", 1)[0] if cells else m
    words = {"idas": "jamctl (IDAS)", "cvodes": "jamctl (CVODES, Adams)", "rk": "jamctl (RK4)",
             "collocation": "jamctl (Radau collocation)",
             "idas-first-segment": "jamctl (IDAS), to the first jam",
             "idas-first-segment-dt20": "jamctl (IDAS), to the first jam, output every 20",
             }  # fmt: skip
    text = words.get(base, base.replace("scipy-", "SciPy "))
    return f"{text}, {cells} cells" if cells else text


def _plot(out, rows):
    from matplotlib.ticker import NullFormatter

    from jamctl.io import plots

    panels = [  # (study, quantity, what the panel shows, the quantity in mathtext)
        (
            "strain",
            "tau_cr_max_ratio",
            "strain space (one shape)",
            r"$\tau_{cr}^{max}/\tau_{cr}^s$",
        ),
        ("homogeneous", "t_jam", "homogeneous time DAE", r"$\hat t_{jam}$"),
        ("layered-tol", "A_field", "layered DAE against its tolerance", r"the field $A(y)$"),
        ("layered-grid", "gamma", "layered DAE against its grid", r"$\gamma(\hat t = 200)$"),
    ]
    fig, axes = plots.subplots(2, 2, figsize=(11, 8))
    for ax, (study, q, what, sym) in zip(axes.ravel(), panels):
        for m in sorted({r[1] for r in rows if r[0] == study}):
            # in the order of the knob (tolerance or grid), as a work-precision curve
            pts = [
                (r[6], r[5])
                for r in rows
                if r[0] == study and r[1] == m and r[3] == q and np.isfinite(r[5]) and r[5] > 0
            ]
            if pts:
                ax.loglog(*zip(*pts), "o-", label=_method_words(m), ms=4)
        ax.xaxis.set_minor_formatter(NullFormatter())  # no overlapping minor labels
        ax.set_xlabel("wall time, s (median of the repeats)")
        ax.set_ylabel(f"absolute error in {sym}")
        ax.set_title(what, fontsize=9)
        ax.legend(fontsize=7)
    plots.save(fig, out / "work_precision.png")


def preset_study(quick: bool, repeats: int, log) -> list[list]:
    """Typical error and cost of each accuracy preset on the bundled scenes."""
    from jamctl.io.scene import PRESETS
    from jamctl.jobs.simulate import simulate_scene

    rows = []
    fig4 = _problems() / "fig4_double_reversal.toml"
    band = _problems() / "layered_disordered_band.toml"

    def fig4_run(acc):
        sc = load_scene(fig4, [("accuracy", acc)])
        sc.cases = sc.cases[:1]
        return simulate_scene(sc, quiet=True)[1][0][4]

    def band_run(acc, cells=None, reltol=None):
        over = [("accuracy", acc), ("output_dt", T_LAYER)]
        if cells:
            over += [("cells", cells)]
        if reltol:
            over += [("reltol", reltol), ("abstol", reltol * 1e-2)]
        sc = load_scene(band, over)
        sc.cases[0].schedule = Schedule.reversals(1.3, [0.0], T_LAYER)
        return simulate_scene(sc, quiet=True)[1][0][3]["gamma"][-1]

    ref4 = _sim_fig4(_fig4_setup(1e-12)[1], 3000.0)
    refb = band_run("precise", cells=256 if quick else 1024, reltol=1e-11)
    refc = Reversal(0.6, tol=1e-14).critical((1.1,))
    for acc, pre in PRESETS.items():
        fig4_run(acc)
        s, t = timed(lambda: fig4_run(acc), repeats)
        rows.append(
            ["preset", acc, pre["reltol"], "t_jam", s["t_jam"], abs(s["t_jam"] - ref4["t_jam"]), t]
        )
        rows.append(
            [
                "preset",
                acc,
                pre["reltol"],
                "gamma_jam",
                s["gamma_jam"],
                abs(s["gamma_jam"] - ref4["gamma_jam"]),
                t,
            ]
        )
        band_run(acc)
        g, t = timed(lambda: band_run(acc), 1 if acc == "precise" else repeats)
        rows.append(["preset", acc, pre["cells"], "layered_gamma_200", g, abs(g - refb), t])
        c, t = timed(lambda: Reversal(0.6, tol=pre["strain_tol"]).critical((1.1,)), repeats)
        rows.append(
            [
                "preset",
                acc,
                pre["strain_tol"],
                "tau_cr_max_ratio",
                c["tau_cr_max_ratio"],
                abs(c["tau_cr_max_ratio"] - refc["tau_cr_max_ratio"]),
                t,
            ]
        )
        log(
            f"preset {acc}: t_jam err {rows[-4][5]:.1e} ({rows[-4][6]:.2f} s), layered err "
            f"{rows[-2][5]:.1e} ({rows[-2][6]:.2f} s), tau_max err {rows[-1][5]:.1e}"
        )
    return rows


def preset_records(rows: list[list], quick: bool) -> list[dict]:
    """One record per accuracy preset from ``preset_study``'s rows: its settings, absolute
    errors against the study's references and median wall times (s)."""
    from jamctl.io.scene import PRESETS

    out = []
    for acc, pre in PRESETS.items():
        got = {r[3]: r for r in rows if r[0] == "preset" and r[1] == acc}
        out.append({
            "preset": acc, **pre,
            "error_t_jam": got["t_jam"][5], "error_gamma_jam": got["gamma_jam"][5],
            "error_band_gamma": got["layered_gamma_200"][5],
            "error_tau_cr_max": got["tau_cr_max_ratio"][5],
            "fig4_case_s": got["t_jam"][6], "band_s": got["layered_gamma_200"][6],
            "tau_cr_max_s": got["tau_cr_max_ratio"][6],
            "band_t_hat": T_LAYER, "band_reference_cells": 256 if quick else 1024,
        })  # fmt: skip
    return out


def run_bench(out: Path, quick: bool = False, repeats: int = 3, quiet: bool = False) -> dict:
    log = _log(quiet)
    t0 = time.perf_counter()
    rows = strain_study(quick, repeats, log)
    rows += homogeneous_study(quick, repeats, log)
    lrows, info = layered_study(quick, repeats, log)
    rows += lrows
    rows += model_level_study(repeats, log)
    rows += preset_study(quick, repeats, log)
    write_csv(out / "work_precision.csv", HEADER, rows)
    orders = {}
    for m in ("rk", "collocation"):
        pts = [
            (r[2], r[5])
            for r in rows
            if r[0] == "strain" and r[1] == m and r[3] == "tau_cr_max_ratio"
        ]
        orders[m] = [
            float(np.log(e0 / e1) / np.log(k1 / k0))
            for (k0, e0), (k1, e1) in zip(pts, pts[1:])
            if e0 > 0 and e1 > 0
        ]
    summary = {
        "quick": quick,
        "repeats": repeats,
        "layered": info,
        "strain_observed_order_in_steps": orders,
        "ratios_at_equal_error": {
            "homogeneous t_jam, scipy-BDF / idas (first segment)": _ratio_at_equal_error(
                rows, "idas-first-segment", "scipy-BDF", "homogeneous", "t_jam"
            ),
            "homogeneous t_jam, scipy-LSODA / idas (first segment)": _ratio_at_equal_error(
                rows, "idas-first-segment", "scipy-LSODA", "homogeneous", "t_jam"
            ),
            "homogeneous t_jam, scipy-BDF / idas (outputs every 20)": _ratio_at_equal_error(
                rows, "idas-first-segment-dt20", "scipy-BDF", "homogeneous", "t_jam"
            ),
            "homogeneous t_jam, scipy-LSODA / idas (outputs every 20)": _ratio_at_equal_error(
                rows, "idas-first-segment-dt20", "scipy-LSODA", "homogeneous", "t_jam"
            ),
            "homogeneous t_jam, scipy-DOP853 / idas (outputs every 20)": _ratio_at_equal_error(
                rows, "idas-first-segment-dt20", "scipy-DOP853", "homogeneous", "t_jam"
            ),
        },
        "wall_s": time.perf_counter() - t0,
    }
    for N in [64] if quick else [64, 256]:
        for m in SCIPY_METHODS:
            summary["ratios_at_equal_error"][f"layered N={N}, scipy-{m} / idas"] = (
                _ratio_at_equal_error(
                    rows, f"idas-N{N}", f"scipy-{m}-N{N}", "layered-tol", "A_field"
                )
            )
    summary["presets"] = preset_records(rows, quick)
    from jamctl.provenance import machine

    summary["measured_on"] = machine()
    write_json(out / "summary.json", summary)
    _plot(out, rows)
    return summary


def work_precision(*, quick: bool = True, repeats: int = 1, quiet: bool = True):
    """The work-precision study of ``jamctl bench`` as a ``WorkPrecisionResult`` (``data`` is
    its summary.json); ``jamctl.work_precision``."""
    from jamctl.api import _job
    from jamctl.io import validate as v

    v.number("repeats", repeats, v.Range(1, 100, integer=True))
    v.boolean("quick", quick)
    return _job("bench", lambda out: run_bench(out, quick, repeats, quiet), "WorkPrecisionResult")
