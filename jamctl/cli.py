"""The ``jamctl`` command."""

from __future__ import annotations

import argparse
import sys

from jamctl.io.scene import SceneError, load_scene, parse_override
from jamctl.model.strain import SolverError
from jamctl.solvers.sweep import ExecutorError


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="jamctl",
        description="Orientation-induced strain hardening, jamming and unjamming "
        "of axisymmetric grains (Amereh & Nadler). Scenes are TOML files (problems/); every "
        "key is described in README.md. Exit status: 2 bad input or infeasible problem, "
        "3 solver failure, 4 a check or verification failed.",
    )
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run a scene file and write result files")
    r.add_argument("scene")
    r.add_argument("--out", required=True, help="output directory")
    r.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a parameter or solver setting (repeatable)",
    )
    r.add_argument("--model", choices=("auto", "homogeneous", "layered"), default=None)
    r.add_argument("--orientation", choices=("auto", "planar", "full"), default=None)
    r.add_argument(
        "--accuracy",
        choices=("fast", "default", "precise"),
        default=None,
        help="accuracy preset (same as --set accuracy=...)",
    )
    r.add_argument("--quiet", action="store_true")

    c = sub.add_parser("critical", help="tau_cr^max, tau_cr^min and gamma_cr for grain shapes")
    c.add_argument("--rg", required=True, help="aspect ratio(s), comma separated, in (-1, 1)")
    c.add_argument("--levels", default="", help="|tau_b|/tau_cr^s levels for gamma_cr")
    c.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="mu_s or normal_stress_coupling (other keys do not enter)",
    )
    c.add_argument("--tol", type=float, default=1e-12, help="relative tolerance (>= 1e-14)")
    c.add_argument(
        "--method",
        choices=("newton", "nlp"),
        default="newton",
        help="tau_cr^max by Newton on dtau_cr/dgamma or by IPOPT",
    )
    c.add_argument("--json", action="store_true", help="print a JSON list")

    p = sub.add_parser("phase-diagram", help="jam/flow phase diagrams (CSV + PNG)")
    p.add_argument("--rg-min", type=float, default=0.05)
    p.add_argument("--rg-max", type=float, default=0.95)
    p.add_argument("--points", type=int, default=46, help="r_g points")
    p.add_argument("--level-min", type=float, default=1.0)
    p.add_argument("--level-max", type=float, default=1.3)
    p.add_argument("--level-points", type=int, default=31)
    p.add_argument("--gamma0-max", type=float, default=8.0, help="largest pre-shear")
    p.add_argument("--gamma0-points", type=int, default=17)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--executor", choices=("serial", "processes", "dask"), default="serial")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address tcp://HOST:PORT")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--out", required=True)
    p.add_argument("--quiet", action="store_true")

    pr = sub.add_parser("protocol", help="design a traction schedule (optimal control)")
    pr.add_argument("scene")
    pr.add_argument("--out", required=True)
    pr.add_argument("--method", choices=("collocation", "multiple-shooting"), default=None)
    pr.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    pr.add_argument("--quiet", action="store_true")

    e = sub.add_parser("export", help="export functions and exact Jacobians (CasADi, C)")
    e.add_argument("scene")
    e.add_argument("--out", required=True)
    e.add_argument("--format", default="casadi,c", help="comma list of: casadi, c")
    e.add_argument("--check", action="store_true", help="verify the exported code")
    e.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    e.add_argument("--model", choices=("auto", "homogeneous", "layered"), default=None)
    e.add_argument("--orientation", choices=("auto", "planar", "full"), default=None)

    b = sub.add_parser(
        "bench",
        help="work-precision study (default) or the critical-shear "
        "benchmark, against SciPy baselines (medians, ratios)",
    )
    b.add_argument(
        "suite", nargs="?", choices=("work-precision", "critical"), default="work-precision"
    )
    b.add_argument("--quick", action="store_true", help="the short study (under two minutes)")
    b.add_argument("--shapes", type=int, default=200)
    b.add_argument("--repeats", type=int, default=3)
    b.add_argument("--out", required=True)
    b.add_argument("--quiet", action="store_true")
    return ap


def _floats(text: str, what: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise SceneError(f"{what}: {text!r} is not a comma-separated list of numbers") from None


def _strain_settings(sets: list[str]) -> tuple[float, bool]:
    """mu_s and normal_stress_coupling from --set (validated like a scene)."""
    from jamctl.io.scene import DEFAULT_PARAMETERS, validate_parameters

    P = dict(DEFAULT_PARAMETERS)
    for key, value in map(parse_override, sets):
        if key not in P:
            raise SceneError(f"--set {key}: unknown key; allowed: {', '.join(sorted(P))}")
        P[key] = value
    validate_parameters("--set", P)
    return P["mu_s"], P["normal_stress_coupling"]


def _critical(args) -> None:
    import json

    from jamctl.jobs.critical import critical_record

    rgs = _floats(args.rg, "--rg")
    levels = _floats(args.levels, "--levels")
    for r in rgs:
        if not -1 < r < 1:
            raise SceneError(f"--rg: {r} is outside the allowed range (-1, 1)")
    if not 1e-14 <= args.tol < 1e-2:
        raise SceneError(f"--tol: {args.tol} is outside the allowed range [1e-14, 1e-2)")
    mu_s, coupling = _strain_settings(args.set)
    recs = [critical_record(r, levels, mu_s, coupling, args.tol, args.method) for r in rgs]
    if args.json:
        print(json.dumps(recs, indent=1, allow_nan=False))
        return
    print(f"{'rg':>7} {'tau_max':>9} {'g_max':>8} {'tau_min':>9} {'g_min':>8}  gamma_cr")
    for r in recs:
        f = lambda v: "    null" if v is None else f"{v:8.5f}"
        gc = ", ".join(
            f"{k}: {'null' if v is None else f'{v:.5f}'}" for k, v in r["gamma_cr"].items()
        )
        print(
            f"{r['rg']:7.3f} {f(r['tau_cr_max_ratio'])} {f(r['gamma_at_max'])} "
            f"{f(r['tau_cr_min_ratio'])} {f(r['gamma_at_min'])}  {gc}"
        )


def _protocol(args) -> int:
    from jamctl.io.output import staged_output
    from jamctl.solvers.protocol import run_protocol

    scene = load_scene(args.scene, [parse_override(s) for s in args.set])
    if scene.kind != "protocol":
        raise SceneError(
            f'{args.scene}: kind: {scene.kind!r}; jamctl protocol needs kind = "protocol"'
        )
    with staged_output(args.out) as stage:
        res = run_protocol(scene, stage, args.method, args.quiet)
    if res["solver"]["status"] != "Solve_Succeeded":
        print(f"jamctl: solver failure: IPOPT {res['solver']['status']}", file=sys.stderr)
        return 3
    if not res["verified"]:
        print(
            f"jamctl: the designed schedule FAILED verification (min margin "
            f"{res['min_margin']:.4g}, jammed {res['jammed_in_verification']})",
            file=sys.stderr,
        )
        return 4
    return 0


def _export(args) -> int:
    from jamctl.io.export import FORMATS, run_export
    from jamctl.io.output import staged_output

    fmts = [f.strip() for f in args.format.split(",") if f.strip()]
    bad = [f for f in fmts if f not in FORMATS]
    if bad or not fmts:
        raise SceneError(f"--format {args.format}: allowed: {', '.join(FORMATS)}")
    scene = load_scene(args.scene, [parse_override(s) for s in args.set])
    with staged_output(args.out) as stage:
        man = run_export(scene, stage, fmts, args.check, args.model, args.orientation)
    print(f"jamctl: exported {len(man['functions'])} functions to {args.out}", file=sys.stderr)
    if args.check:
        c = man["check"]
        print(
            f"  check: {'passed' if c['passed'] else 'FAILED'}: loaded {c['max_rel_diff_loaded']}"
            f", compiled {c['max_rel_diff_compiled']}, vs finite differences "
            f"{c['max_rel_diff_fd']:.1e}, non-finite {c['nonfinite']} "
            f"({c['evaluations']} evaluations)",
            file=sys.stderr,
        )
        if not c["passed"]:
            return 4
    return 0


def _bench(args) -> None:
    from jamctl.bench.critical import bench_critical
    from jamctl.io.output import staged_output, write_json

    if args.suite == "work-precision":
        import json

        from jamctl.bench.workprecision import run_bench

        with staged_output(args.out) as stage:
            res = run_bench(stage, args.quick, args.repeats, args.quiet)
        print(json.dumps(res, indent=1))
        return
    if args.shapes < 2 or args.repeats < 1:
        raise SceneError("--shapes/--repeats: need shapes >= 2 and repeats >= 1")
    res = bench_critical(args.shapes, args.repeats, quiet=args.quiet)
    with staged_output(args.out) as stage:
        write_json(stage / "bench_critical.json", res)
    m = res["median_s"]
    print(
        f"critical, {args.shapes} shapes: jamctl {m['jamctl']:.3f} s, SciPy {m['scipy']:.3f} s "
        f"(median of {args.repeats}); SciPy/jamctl = {res['speedup_scipy_over_jamctl']:.1f}"
    )
    for who in ("jamctl", "scipy"):
        e = res["error_vs_reference"][who]
        print(
            f"  {who:6} max rel. error: "
            + ", ".join(f"{q} {v['max_rel_error']:.1e}" for q, v in e.items())
        )


def _phase(args) -> None:
    from jamctl.io.output import staged_output
    from jamctl.jobs.critical import phase_diagram
    from jamctl.solvers.phase import Settings

    mu_s, coupling = _strain_settings(args.set)
    if not (-1 < args.rg_min < args.rg_max < 1) or args.points < 2:
        raise SceneError("--rg-min/--rg-max/--points: need -1 < rg-min < rg-max < 1, points >= 2")
    if not (0 < args.level_min < args.level_max) or args.level_points < 2:
        raise SceneError("--level-min/--level-max: need 0 < level-min < level-max")
    with staged_output(args.out) as stage:
        phase_diagram(
            stage,
            args.rg_min,
            args.rg_max,
            args.points,
            args.level_min,
            args.level_max,
            args.level_points,
            args.gamma0_max,
            args.gamma0_points,
            Settings(mu_s, coupling),
            args.executor,
            args.scheduler,
            args.workers,
            args.quiet,
        )


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.cmd == "run":
            from jamctl.jobs.simulate import run_scene

            sets = [parse_override(s) for s in args.set]
            if args.accuracy:
                sets.append(("accuracy", args.accuracy))
            scene = load_scene(args.scene, sets)
            run_scene(scene, args.out, args.model, args.orientation, args.quiet)
        elif args.cmd == "critical":
            _critical(args)
        elif args.cmd == "phase-diagram":
            _phase(args)
        elif args.cmd == "bench":
            _bench(args)
        elif args.cmd == "export":
            return _export(args)
        elif args.cmd == "protocol":
            return _protocol(args)
    except (SceneError, ExecutorError) as e:
        print(f"jamctl: error: {e}", file=sys.stderr)
        return 2
    except SolverError as e:
        print(f"jamctl: solver failure: {e}", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
