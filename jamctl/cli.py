"""The ``jamctl`` command: a thin layer over the public API (:mod:`jamctl.api`).

Every flag is checked by the one validation layer (:mod:`jamctl.io.validate`) before any work;
``--out`` follows the rule of :mod:`jamctl.io.output`. Exit statuses: 0 success, 2 bad input or
infeasible problem, 3 solver failure, 4 a check or verification failed, 70 internal error (a
bug; ``--debug`` or ``JAMCTL_DEBUG=1`` shows its traceback), 130/143 interrupted
(SIGINT/SIGTERM).
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import time
from contextlib import contextmanager

from jamctl import interrupt
from jamctl.errors import InputError, JamctlError

EPILOG = (
    "Exit status: 0 success; 2 bad input, refused --out, work bound or infeasible problem; "
    "3 solver failure; 4 a check or verification failed; 70 internal error (a bug: please "
    "report it with --debug); 130 interrupted (Ctrl-C), 143 terminated (SIGTERM). --out: a "
    "new or empty directory, or one jamctl wrote, is replaced as a whole on success; anything "
    "else needs --overwrite (never the current directory, a parent of it, the home directory "
    "or one holding the scene)."
)
SET_HELP = (
    "override a [parameters] or [solver] key of the scene, e.g. rg=0.5, cells=128, "
    "normal_stress_coupling=false (repeatable; same checks as the scene file)"
)


#: Exit status of an internal error (a bug): EX_SOFTWARE of sysexits.h.
EX_SOFTWARE = 70
#: Environment variable that shows the traceback of an internal error (as ``--debug``).
DEBUG_ENV = "JAMCTL_DEBUG"


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``jamctl: error: ...``, exit 2) instead of usage dumps."""

    def error(self, message: str):
        import re

        bad = re.match(r"argument COMMAND: invalid choice: '([^']*)' \(choose from (.*)\)", message)
        if bad:  # a mistyped command: the nearest one
            import difflib

            names = re.findall(r"'([^']*)'", bad.group(2))
            near = difflib.get_close_matches(bad.group(1), names, n=1)
            message = (f"unknown command '{bad.group(1)}'"
                       + (f"; did you mean {near[0]}?" if near else "")
                       + f"; allowed: {', '.join(names)}")  # fmt: skip
        self.exit(2, f"jamctl: error: {message} (see {self.prog} --help)\n")


def _version() -> str:
    import platform

    import casadi
    import numpy

    from jamctl import __version__

    return (
        f"jamctl {__version__} (CasADi {casadi.__version__}, NumPy {numpy.__version__}, "
        f"Python {platform.python_version()})"
    )


class _Version(argparse.Action):
    """``--version``: versions are read only when asked for (CasADi is not imported otherwise)."""

    def __init__(self, option_strings, dest, **kw):
        super().__init__(option_strings, dest, nargs=0, help="print the versions and exit")

    def __call__(self, parser, namespace, values, option_string=None):
        print(_version())
        parser.exit(0)


DEBUG_HELP = (
    f"show the traceback of an internal error (also {DEBUG_ENV}=1); without it an internal "
    f"error is one line and exit status {EX_SOFTWARE}"
)


class _SubParser(_Parser):
    """A command's parser: ``--debug`` is accepted after the command too."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.add_argument("--debug", action="store_true", help=argparse.SUPPRESS)


def _add_out(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--out", required=True, metavar="DIR", help=f"output directory for {what}")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace --out even if it is a non-empty directory jamctl did not write",
    )


def _add_quiet(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--quiet",
        action="store_true",
        help="print nothing but errors (default: progress and "
        "a summary on stderr; progress lines only on a terminal)",
    )


def _add_reduction(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--model",
        choices=("auto", "homogeneous", "layered"),
        default=None,
        help="force the spatial model (default: the scene's solver.model, auto = the least "
        "exact one); a model that is not exact for the scene is refused",
    )
    p.add_argument(
        "--orientation",
        choices=("auto", "planar", "full"),
        default=None,
        help="force the orientation unknowns: planar (3) or full (6); default: solver.orientation",
    )


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="jamctl",
        description="Orientation-induced strain hardening, jamming and unjamming of "
        "axisymmetric grains (Amereh & Nadler). Scenes are TOML files or bundled scenes by name "
        "(jamctl scenes); every key is described in the documentation (Scene files). Tractions "
        "are levels |tau_b|/tau_cr^s, time is "
        "t_hat = t sqrt(sigma_n/rho_s)/H, stresses are in units of sigma_n.",
        epilog=EPILOG,
    )
    ap.add_argument("--version", action=_Version)
    ap.add_argument("--debug", action="store_true", help=DEBUG_HELP)
    sub = ap.add_subparsers(dest="cmd", metavar="COMMAND", parser_class=_SubParser)

    r = sub.add_parser("run", help="run a scene file and write its result files", epilog=EPILOG)
    r.add_argument("scene", help="scene file (TOML) or a bundled scene's name (jamctl scenes), "
                   "of any kind")  # fmt: skip
    _add_out(r, "summary.json, CSV and PNG files")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    _add_reduction(r)
    r.add_argument(
        "--accuracy",
        choices=("fast", "default", "precise"),
        default=None,
        help="accuracy preset: tolerances, output step, cells and strain tolerance together "
        "(same as --set accuracy=...; default: the scene's, else default)",
    )
    r.add_argument(
        "--force",
        action="store_true",
        help="run even if the job exceeds the work bounds (estimated > 30 min, > 8 GiB or > 2e6 "
        "output points per case)",
    )
    _add_quiet(r)

    c = sub.add_parser(
        "critical", help="tau_cr^max, tau_cr^min and gamma_cr for grain shapes", epilog=EPILOG
    )
    c.add_argument(
        "--rg",
        required=True,
        help="aspect ratio(s) r_g = (l - d)/(l + d), comma separated, each in (-1, 1); "
        "negative = oblate (e.g. --rg -0.5,0.6)",
    )
    c.add_argument(
        "--levels",
        default=None,
        help="traction levels |tau_b|/tau_cr^s (> 0, comma separated) at which to report the "
        "strain gamma_cr where the layer jams (default: none)",
    )
    c.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="mu_s (static friction, > 0; default 0.38), normal_stress_coupling (true/false; "
        "default true) or an Eq. (5) key (lambda_k, psi_c, psi_k, eta_c, eta_k, lam, psi, eta, "
        "rate_magnitude); other keys do not enter the strain-space answer and are refused",
    )
    c.add_argument(
        "--tol",
        type=float,
        default=1e-12,
        help="relative tolerance of the strain-space solves, in [1e-14, 1e-2] (default 1e-12)",
    )
    c.add_argument(
        "--method",
        choices=("newton", "nlp"),
        default="newton",
        help="tau_cr^max by Newton on dtau_cr/dgamma = 0 (default) or as an NLP by IPOPT",
    )
    c.add_argument("--json", action="store_true", help="print a JSON list instead of a table")
    c.add_argument(
        "--sensitivities",
        action="store_true",
        help="add exact derivatives of every answer in rg, mu_s and the Eq. (5) entries (JSON)",
    )

    p = sub.add_parser("phase-diagram", help="jam/flow phase diagrams (CSV + PNG)", epilog=EPILOG)
    p.add_argument(
        "--rg-min", type=float, default=0.05, help="smallest r_g, in (-1, 1) (default 0.05)"
    )
    p.add_argument(
        "--rg-max", type=float, default=0.95, help="largest r_g, in (rg-min, 1) (default 0.95)"
    )
    p.add_argument("--points", type=int, default=46, help="r_g points, >= 2 (default 46)")
    p.add_argument(
        "--level-min",
        type=float,
        default=1.0,
        help="lowest level |tau_b|/tau_cr^s of the map, > 0 (default 1.0)",
    )
    p.add_argument(
        "--level-max", type=float, default=1.3, help="highest level, > level-min (default 1.3)"
    )
    p.add_argument("--level-points", type=int, default=31, help="levels, >= 2 (default 31)")
    p.add_argument(
        "--gamma0-max",
        type=float,
        default=8.0,
        help="largest pre-shear strain gamma_0 from isotropy, >= 0 (default 8)",
    )
    p.add_argument(
        "--gamma0-points", type=int, default=17, help="pre-shear strains, >= 1 (default 17)"
    )
    p.add_argument(
        "--uncertainty",
        default=None,
        metavar="FILE",
        help="parameter means and covariance (a calibration.json, or a TOML [uncertainty] "
        "table of name = [mean, sd]): the boundary's band, linearised and sampled",
    )
    p.add_argument("--samples", type=int, default=None, help="draws for the sampled band (200)")
    p.add_argument("--seed", type=int, default=None, help="seed of the draws (0)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="mu_s, normal_stress_coupling or an Eq. (5) key, as for critical",
    )
    p.add_argument(
        "--executor",
        choices=("serial", "processes", "dask"),
        default="serial",
        help="where the sweep runs: this process (default), local processes, or Dask",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="tcp://HOST:PORT",
        help="Dask scheduler address (default: a local cluster on 127.0.0.1)",
    )
    p.add_argument(
        "--workers", type=int, default=None, help="worker processes, >= 1 (default: one per core)"
    )
    _add_out(p, "phase_boundary.csv, phase_map.csv, preshear_threshold.csv and PNGs")
    p.add_argument(
        "--force",
        action="store_true",
        help="run even if the sweep exceeds the work bounds (1e5 solves, 5000 samples)",
    )
    _add_quiet(p)

    pr = sub.add_parser(
        "protocol", help="design a traction schedule (optimal control)", epilog=EPILOG
    )
    pr.add_argument("scene", help='scene file with kind = "protocol"')
    _add_out(pr, "protocol.json, protocol.csv and protocol.png")
    pr.add_argument(
        "--method",
        choices=("collocation", "multiple-shooting"),
        default=None,
        help="transcription (default: the scene's protocol.method, else collocation)",
    )
    pr.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    pr.add_argument("--force", action="store_true",
                    help="a robust design with more than 25 scenarios")  # fmt: skip
    _add_quiet(pr)

    ct = sub.add_parser(
        "control", help="closed-loop traction control: NMPC with moving-horizon estimation",
        epilog=EPILOG,
    )  # fmt: skip
    ct.add_argument("scene", help='scene file with kind = "control"')
    _add_out(ct, "control.json, control.csv and control.png (plants.csv with --plants)")
    ct.add_argument("--plants", type=int, default=None, metavar="N",
                    help="also run N plants drawn from [plant.spread] (closed loop and the "
                    "open-loop designs on each)")  # fmt: skip
    ct.add_argument("--codegen", action="store_true",
                    help="also run with the NLP functions generated as C and compiled (needs a "
                    "C compiler); moves checked against the interpreted ones")  # fmt: skip
    _add_executor(ct, "where the --plants runs go")
    ct.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    ct.add_argument("--force", action="store_true", help="more than 200 plants")
    _add_quiet(ct)

    c = sub.add_parser(
        "calibrate", help="fit the model's parameters to data (weighted least squares)",
        epilog=EPILOG,
    )  # fmt: skip
    c.add_argument("scene", help='scene file with kind = "calibrate"')
    _add_out(c, "calibration.json, residuals.csv, fit.png and fitted.toml")
    _add_executor(c, "how the starts run (calibrate.starts of the scene)")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    c.add_argument("--force", action="store_true", help="more than 64 starts")
    _add_quiet(c)

    e = sub.add_parser(
        "export", help="export functions and exact Jacobians (CasADi, C)", epilog=EPILOG
    )
    e.add_argument("scene", help="scene file whose model (cells, orientation, beta) is exported")
    _add_out(e, "the exported functions, C code and manifest.json")
    e.add_argument("--format", default="casadi,c", help="comma list of: casadi, c (default both)")
    e.add_argument("--compile", default="O2", choices=("O2", "O1", "O0", "off"),
                   help="the C compiler's optimisation level for jamctl_model.so (default O2; "
                   "the compile grows fast with the cells: O0 took a fifth of O2's time at 128 "
                   "cells), or off: the C source only")  # fmt: skip
    e.add_argument(
        "--check",
        action="store_true",
        help="reload and evaluate every exported function against the in-process "
        "model and finite differences (exit 4 if it fails)",
    )
    e.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    e.add_argument("--force", action="store_true",
                   help="export more cells than jamctl run accepts (4096)")  # fmt: skip
    _add_reduction(e)
    _add_quiet(e)

    sc = sub.add_parser(
        "scenes", help="list the bundled scenes, or copy one to edit", epilog=EPILOG,
        description="jamctl scenes: list the bundled scenes; jamctl scenes copy NAME DIR: copy "
        "one into DIR (a name also works wherever a scene file is expected: jamctl run NAME)",
    )  # fmt: skip
    sc.add_argument("action", nargs="?", choices=("list", "copy"), default="list",
                    help="list (default) or copy")  # fmt: skip
    sc.add_argument("name", nargs="?", help="with copy: the bundled scene's name")
    sc.add_argument("dest", nargs="?", metavar="DIR", help="with copy: the target directory")

    b = sub.add_parser(
        "bench",
        help="measurements against SciPy baselines (medians, ratios): work-precision "
        "(default), critical, time-to-answer, jamming, calibrate, protocol, control, letter",
        epilog=EPILOG,
    )
    b.add_argument(
        "suite",
        nargs="?",
        choices=(
            "work-precision",
            "critical",
            "time-to-answer",
            "jamming",
            "calibrate",
            "protocol",
            "control",
            "letter",
        ),  # fmt: skip
        default="work-precision",
        help="which benchmark (default work-precision); time-to-answer times whole processes "
        "(imports and set-up included) against plain SciPy scripts, alternately; jamming "
        "measures the stress criterion (t_jam against jam_margin, the band's jammed cells); "
        "calibrate times a Fig. 2-sized fit against scipy.optimize.least_squares; protocol "
        "times robust and nominal designs against each other (whole processes); control "
        "times the closed loop's decision, interpreted and generated, against the plant's "
        "sample; letter fits readings of the model to the Letter's numbers",
    )
    b.add_argument(
        "--quick",
        action="store_true",
        help="the short work-precision study (~15 s instead of ~25 s)",
    )
    b.add_argument(
        "--shapes",
        type=int,
        default=None,
        help="critical and time-to-answer suites: shapes r_g in [0.05, 0.95], >= 2 (default 200)",
    )
    b.add_argument(
        "--repeats",
        type=int,
        default=None,
        help="timed repeats per measurement (the median is reported), >= 1 (default 3); not "
        "for the jamming and letter studies (nothing timed)",
    )
    _add_out(b, "work_precision.csv / bench_critical.json, summary.json and PNG")
    _add_quiet(b)
    return ap


#: Flags that take a value which may start with "-" (a negative number or list of them).
_VALUE_FLAGS = (
    "--rg",
    "--levels",
    "--rg-min",
    "--rg-max",
    "--level-min",
    "--level-max",
    "--gamma0-max",
    "--tol",
    "--set",
    "--points",
    "--level-points",
    "--gamma0-points",
    "--workers",
    "--shapes",
    "--repeats",
)
_NUMERIC = re.compile(r"^-[\d.]")


def _join_negative_values(argv: list[str]) -> list[str]:
    """``--rg -0.5,0.6`` -> ``--rg=-0.5,0.6`` (argparse would read -0.5,0.6 as an option)."""
    out, k = [], 0
    while k < len(argv):
        a = argv[k]
        if a in _VALUE_FLAGS and k + 1 < len(argv) and _NUMERIC.match(argv[k + 1]):
            out.append(f"{a}={argv[k + 1]}")
            k += 2
        else:
            out.append(a)
            k += 1
    return out


def _overrides(sets: list[str]) -> list[tuple[str, object]]:
    from jamctl.io.overrides import parse_override

    return [parse_override(s) for s in sets]


def _strain_settings(sets: list[str]) -> tuple[float | None, bool | None, dict]:
    """mu_s, normal_stress_coupling (None: not given) and the Eq. (5) keys from --set; any
    other key is refused (it does not enter the strain-space answer)."""
    from jamctl.api import SHAPE_KEYS
    from jamctl.io import validate as v

    mu_s, coupling, shape = None, None, {}
    for key, value in _overrides(sets):
        if key == "mu_s":
            mu_s = v.number("--set mu_s", value, v.POSITIVE)
        elif key == "normal_stress_coupling":
            coupling = v.boolean("--set normal_stress_coupling", value)
        elif key in SHAPE_KEYS:
            shape[key] = value  # validated with the scene keys (api.critical_shear)
        else:
            raise InputError(
                f"--set {key}: does not enter this command (shapes are --rg); "
                f"allowed: mu_s, normal_stress_coupling, {', '.join(SHAPE_KEYS)}"
            )
    return mu_s, coupling, shape


def _run(args) -> int:
    from jamctl.api import run_scene
    from jamctl.io.output import check_target
    from jamctl.io.scene import load_scene

    check_target(args.out, args.overwrite)
    sets = _overrides(args.set)
    if args.accuracy:
        sets.append(("accuracy", args.accuracy))
    scene = load_scene(args.scene, sets)
    if scene.kind != "simulate":
        for flag in ("model", "orientation", "accuracy"):
            if getattr(args, flag):
                raise InputError(
                    f"{args.scene}: --{flag}: does not apply to a kind = "
                    f'"{scene.kind}" scene; allowed: only with kind = "simulate"'
                )
        if args.force:
            raise InputError(f'{args.scene}: --force: applies to kind = "simulate" only')
    if scene.kind == "simulate":
        res = run_scene(scene, model=args.model, orientation=args.orientation, quiet=args.quiet,
                        force=args.force)  # fmt: skip
    else:
        res = run_scene(scene, quiet=args.quiet)
    res.save(args.out, args.overwrite)
    if scene.kind == "protocol":
        return _protocol_status(res.data)
    if scene.kind == "calibrate":
        return _fit_status(res, args)
    if scene.kind == "control":
        return _control_status(res.data)
    if scene.kind == "simulate" and not args.quiet:
        for c in res.summary["cases"]:
            f = lambda v: "     —" if v is None else f"{v:6.4g}"  # noqa: E731
            print(f"  {c['label']:>8}: jammed={c['jammed']!s:5} t_jam={f(c['t_jam'])} "
                  f"gamma_jam={f(c['gamma_jam'])} gamma_cr={f(c['gamma_cr'])} "
                  f"t_unjam={f(c['t_unjam'])} t_recover={f(c['t_recover'])} "
                  f"({c['wall_s']:.2f} s)", file=sys.stderr)  # fmt: skip
            if c.get("solver_retries"):
                r = c["solver_retries"]
                print(f"jamctl: note: case {c['label']}: IDAS failed on {r['count']} "
                      f"interval(s) (first at t_hat = {r['first_t_hat']:.4g}: {r['why']}); "
                      "each was integrated again in shorter steps", file=sys.stderr)  # fmt: skip
    return 0


def _critical(args) -> int:
    import json

    from jamctl.api import critical_shear
    from jamctl.io import validate as v

    if args.sensitivities and not args.json:
        raise InputError("--sensitivities: only with --json (the table has no room for them)")
    rgs = v.number_list("--rg", args.rg, v.OPEN_UNIT)
    levels = [] if args.levels is None else v.number_list("--levels", args.levels, v.POSITIVE)
    levels = v.distinct_levels("--levels", levels)
    tol = v.number("--tol", args.tol, v.Range(1e-14, 1e-2))
    mu_s, coupling, shape = _strain_settings(args.set)
    mu_s = 0.38 if mu_s is None else mu_s
    coupling = True if coupling is None else coupling
    with _as_flags(api="critical_shear", flags="--rg, --set"):
        res = critical_shear(
            rgs, levels, mu_s=mu_s, normal_stress_coupling=coupling, tol=tol, method=args.method,
            sensitivities=args.sensitivities, **shape,
        )  # fmt: skip
    recs = [c.to_dict() for c in res]
    if args.json:
        # indented on a terminal; compact when piped (the C encoder: 1 ms against 24 ms for
        # 200 shapes)
        print(json.dumps(recs, indent=1 if sys.stdout.isatty() else None, allow_nan=False))
        return 0
    reading = ("p from sigma_yy = -sigma_n (normal_stress_coupling = true)" if coupling
               else "p = sigma_n (normal_stress_coupling = false)")  # fmt: skip
    print(f"# tau_cr/tau_cr^s after a reversal; pressure: {reading}; gamma_cr: strain where the "
          "level is reached")  # fmt: skip
    print(_model_line(recs[0]["provenance"]))
    print(f"{'rg':>7} {'tau_max':>9} {'g_max':>8} {'tau_min':>9} {'g_min':>8}  gamma_cr")
    for r in recs:
        f = lambda x: "     n/a" if x is None else f"{x:8.5f}"
        gc = ", ".join(
            f"{k}: {'not reached' if x is None else f'{x:.5f}'}" for k, x in r["gamma_cr"].items()
        )
        print(
            f"{r['rg']:>7.6g} {f(r['tau_cr_max_ratio'])} {f(r['gamma_at_max'])} "
            f"{f(r['tau_cr_min_ratio'])} {f(r['gamma_at_min'])}  {gc}"
        )
    return 0


def _model_line(prov: dict) -> str:
    """A comment line of what produced a table: every model constant and the solver settings
    (a ``provenance`` block), and the versions."""
    m, sol = prov["model"], prov["solver"]
    direct = [f"{k} = {x:g} (given)" for k, x in m["eq5_given_directly"].items() if x is not None]
    consts = [f"mu_s = {m['mu_s']:g}", *(f"{k} = {x:g}" for k, x in m["eq5_constants"].items()),
              *direct, f"rate_magnitude = {m['rate_magnitude']}"]  # fmt: skip
    how = ", ".join(f"{k} = {x:g}" if isinstance(x, float) else f"{k} = {x}" for k, x in
                    sol.items())  # fmt: skip
    who = ", ".join(f"{k} {x}" for k, x in prov["produced_by"].items())
    return f"# model: {', '.join(consts)}; solver: {how}; {who}"


def _add_executor(p, what: str) -> None:
    """``--executor``, ``--workers``, ``--scheduler`` of a command whose work runs through the
    sweep executor (``what`` it runs)."""
    p.add_argument("--executor", choices=("serial", "processes", "dask"), default="serial",
                   help=what)  # fmt: skip
    p.add_argument("--workers", type=int, default=None, help="processes or Dask workers")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address")


def _check_executor_flags(args) -> None:
    """--scheduler and --workers only with an executor that uses them; --workers in range."""
    from jamctl.solvers.sweep import check_workers

    check_workers(args.workers)
    if args.scheduler is not None and args.executor != "dask":
        raise InputError("--scheduler: applies to --executor dask only")
    if args.workers is not None and args.executor == "serial":
        raise InputError(
            "--workers: does not apply to --executor serial; allowed: with processes or dask"
        )


def _phase(args) -> int:
    from jamctl.api import phase_diagram
    from jamctl.io import bounds
    from jamctl.io.output import check_target

    check_target(args.out, args.overwrite)
    _check_executor_flags(args)
    for flag in ("samples", "seed"):
        if getattr(args, flag) is not None and args.uncertainty is None:
            raise InputError(f"--{flag}: applies with --uncertainty only")
    args.samples = 200 if args.samples is None else args.samples
    args.seed = 0 if args.seed is None else args.seed
    mu_s, coupling, shape = _strain_settings(args.set)
    bounds.phase_solves(args.points, args.level_points, args.gamma0_points, "phase-diagram",
                        "--points, --level-points or --gamma0-points", args.force)  # fmt: skip
    keys = ("rg_min", "rg_max", "points", "level_min", "level_max", "level_points",
            "gamma0_max", "gamma0_points")  # fmt: skip
    grid = {k: getattr(args, k) for k in keys}
    with _as_flags(*grid, "samples", "seed"):
        res = phase_diagram(
            **grid,
            mu_s=mu_s,
            normal_stress_coupling=coupling,
            executor=args.executor,
            scheduler=args.scheduler,
            workers=args.workers,
            quiet=args.quiet,
            uncertainty=args.uncertainty,
            samples=args.samples,
            seed=args.seed,
            force=args.force,
            **shape,
        )
    res.save(args.out, args.overwrite)
    if not args.quiet:
        t, r = res.tau_cr_max_ratio, res.rg
        k = int(t.argmax())
        print(f"jamming boundary tau_cr^max/tau_cr^s over r_g in [{r[0]:g}, {r[-1]:g}]: "
              f"{t.min():.4f} to {t[k]:.4f} (peak at r_g = {r[k]:.4g}); a reversal below it "
              "jams", file=sys.stderr)  # fmt: skip
        unc = res.data.get("uncertainty")
        if unc:
            print(uncertainty_line(unc), file=sys.stderr)
    return 0


#: Above this relative difference of the two bands' sd (and 3 standard errors of a sampled sd,
#: 3 / sqrt(2 (n - 1)) for n draws), the summary says the linearised band does not describe
#: the spread: it assumes a small, untruncated one.
BANDS_DIFFER = 0.2


def uncertainty_line(unc: dict) -> str:
    """The phase diagram's uncertainty in one line: draws, truncated mass, failures, and
    whether the linearised band agrees with the sampled one."""
    n = unc["samples"]
    line = (f"uncertainty: {n} draws, {unc['truncated_mass']:.1%} of the mass outside the "
            f"admissible set cut off, {len(unc['failed_samples'])} failed")  # fmt: skip
    diff = unc.get("max_rel_diff_sd_sampled_vs_linear")
    if diff is not None and diff > max(BANDS_DIFFER, 3.0 / (2.0 * max(n - 1, 1)) ** 0.5):
        line += (f"; the linearised band's sd differs from the sampled one by up to "
                 f"{diff:.0%}: the spread is too wide (or too truncated) for it, read the "
                 "sampled band")  # fmt: skip
    return line


@contextmanager
def _as_flags(*names: str, api: str | None = None, flags: str = ""):
    """An input error that names an API keyword (``rg_max: ...``) names the command's flag
    instead (``--rg-max: ...``); one that names the API function ``api`` names ``flags``."""
    try:
        yield
    except InputError as e:
        msg = str(e)
        for n in names:
            if msg.startswith(f"{n}:"):
                raise type(e)("--" + n.replace("_", "-") + msg[len(n) :]) from None
        if api is not None and msg.startswith(f"{api}: "):
            raise type(e)(f"{flags}: {msg[len(api) + 2 :]}") from None
        raise


def _reached(s: dict) -> str:
    """``"gamma 4.971 of 5, "`` of a scenario's verification (empty where it is not given)."""
    if s.get("gamma_reached") is None or s.get("gamma_goal") is None:
        return ""
    return f"gamma {s['gamma_reached']:.5g} of {s['gamma_goal']:.5g}, "


def _protocol_status(res: dict) -> int:
    if res["solver"]["status"] != "Solve_Succeeded":
        print(f"jamctl: solver failure: IPOPT {res['solver']['status']}", file=sys.stderr)
        return 3
    if not res["verified"]:
        if "scenarios" in res:  # robust: one line naming the scenarios that failed
            bad = [s for s in res["scenarios"] if not s["verified"]]
            what = ", ".join(f"{s['label']} (min margin {s['min_margin']:.4g}, {_reached(s)}"
                             f"jammed {s['jammed']})" for s in bad[:4])  # fmt: skip
            more = f" and {len(bad) - 4} more" if len(bad) > 4 else ""
            print(f"jamctl: check failed: the robust schedule FAILED verification on "
                  f"{len(bad)} of {len(res['scenarios'])} scenarios: {what}{more}",
                  file=sys.stderr)  # fmt: skip
            return 4
        print(
            f"jamctl: check failed: the designed schedule FAILED verification (min margin "
            f"{res['min_margin']:.4g} of the {res['margin']:g} required, gamma "
            f"{res['gamma_reached']:.5g} of the goal {res['gamma_goal']:.5g}, jammed "
            f"{res['jammed_in_verification']})",
            file=sys.stderr,
        )
        return 4
    return 0


def _scene_of_kind(args, kind: str):
    """The scene of a command for one kind of scene: ``--out`` checked first, then the scene
    loaded with its ``--set`` overrides and its kind checked."""
    from jamctl.io.output import check_target
    from jamctl.io.scene import load_scene

    check_target(args.out, args.overwrite)
    scene = load_scene(args.scene, _overrides(args.set))
    if scene.kind != kind:
        raise InputError(
            f'{args.scene}: kind: {scene.kind!r}; jamctl {args.cmd} needs kind = "{kind}"'
        )
    return scene


def _protocol(args) -> int:
    from jamctl.api import design_protocol

    scene = _scene_of_kind(args, "protocol")
    res = design_protocol(scene, method=args.method, quiet=args.quiet, force=args.force)
    res.save(args.out, args.overwrite)
    return _protocol_status(res.data)


def _control_status(res: dict) -> int:
    """Exit 4 when the closed loop jammed the plant or missed the goal (the files are written:
    they show how); fallbacks to the safest move are reported."""
    s = res["summary"]
    if s["fallbacks"]:
        fell = [r for r in res.get("steps", []) if r["controller"]["fallback"]]
        where = ", ".join(f"{r['t_hat']:g}" for r in fell[:3]) + (" ..." if len(fell) > 3 else "")
        why = fell[0]["controller"]["status"].split("; ")[-1] if fell else ""
        print(f"jamctl: the controller's OCP had no solution at {s['fallbacks']} of "
              f"{len(res.get('steps', [])) - 1} samples (t_hat = {where}; {why}); the safest "
              "admissible move (towards level_max) was applied there", file=sys.stderr)  # fmt: skip
    if s["estimator_failures"]:
        print(f"jamctl: the MHE's NLP failed at {s['estimator_failures']} samples; the estimate "
              "moved on by one filter step there", file=sys.stderr)  # fmt: skip
    if s["jammed"] or not s["goal_reached"]:
        what = (f"jammed the plant at t_hat = {s['t_jam']:.6g}" if s["jammed"] else
                f"missed the goal (gamma {s['gamma_final']:.4g})")  # fmt: skip
        print(f"jamctl: check failed: the closed loop {what}", file=sys.stderr)
        return 4
    return 0


def _control(args) -> int:
    from jamctl.api import control

    _check_executor_flags(args)
    if args.plants is not None:  # (the API's message would name its keyword)
        from jamctl.io import validate as v

        v.number("--plants", args.plants, v.COUNT)
    scene = _scene_of_kind(args, "control")
    res = control(scene, plants=args.plants, codegen=args.codegen, executor=args.executor,
                  workers=args.workers, scheduler=args.scheduler, quiet=args.quiet,
                  force=args.force)  # fmt: skip
    res.save(args.out, args.overwrite)
    return _control_status(res.data)


def _calibrate(args) -> int:
    from jamctl.api import calibrate
    from jamctl.io.output import check_target
    from jamctl.io.scene import load_scene

    check_target(args.out, args.overwrite)
    _check_executor_flags(args)
    scene = load_scene(args.scene, _overrides(args.set))
    res = calibrate(scene, executor=args.executor, workers=args.workers,
                    scheduler=args.scheduler, quiet=args.quiet, force=args.force)  # fmt: skip
    res.save(args.out, args.overwrite)
    return _fit_status(res, args)


def _fit_status(res, args) -> int:
    """Exit 4 on a lack of fit (the files are written); a note for other statuses."""
    status = res.data["status"]
    if status.startswith("lack of fit"):
        print(f"jamctl: check failed: {status}; files written to {args.out}", file=sys.stderr)
        return 4
    if not args.quiet:
        for note in ([status] if status != "ok" else []) + res.data.get("notes", []):
            print(f"jamctl: note: {note}", file=sys.stderr)
    return 0


def _export(args) -> int:
    from jamctl.api import export
    from jamctl.io.export import FORMATS
    from jamctl.io.output import check_target
    from jamctl.io.scene import load_scene

    check_target(args.out, args.overwrite)
    fmts = [f.strip() for f in args.format.split(",")]
    bad = [f for f in fmts if f not in FORMATS]
    if bad or not fmts:
        raise InputError(
            f"--format: {args.format!r} is not allowed; allowed: a comma list of "
            f"{', '.join(FORMATS)}"
        )
    scene = load_scene(args.scene, _overrides(args.set))
    res = export(
        scene, formats=fmts, check=args.check, model=args.model, orientation=args.orientation,
        force=args.force, compile=args.compile,
    )  # fmt: skip
    res.save(args.out, args.overwrite)
    man = res.data
    if not args.quiet:
        print(f"jamctl: exported {len(man['functions'])} functions to {args.out}",
              file=sys.stderr)  # fmt: skip
    if args.check and not (args.quiet and man["check"]["passed"]):  # a failed check always
        c = man["check"]
        print(
            f"  check: {'passed' if c['passed'] else 'FAILED'}: loaded "
            f"{c['max_rel_diff_loaded']}, compiled {c['max_rel_diff_compiled']}, vs finite "
            f"differences {c['max_rel_diff_fd']:.1e}, non-finite {c['nonfinite']} "
            f"({c['evaluations']} evaluations)",
            file=sys.stderr,
        )
        if not c["passed"]:
            return 4
    return 0


def _bench(args) -> int:
    import json

    from jamctl.io import validate as v
    from jamctl.io.output import check_target, staged_output, write_json

    check_target(args.out, args.overwrite)
    if args.suite in ("jamming", "letter") and args.repeats is not None:
        raise InputError(
            f"--repeats: does not apply to the {args.suite} suite (nothing is timed); allowed: "
            "with work-precision, critical, time-to-answer, calibrate, protocol, control"
        )
    args.repeats = 3 if args.repeats is None else args.repeats
    v.number("--repeats", args.repeats, v.Range(1, 100, integer=True))
    if args.suite == "work-precision" and args.shapes is not None:
        raise InputError(
            "--shapes: does not apply to the work-precision suite; allowed: with "
            "critical or time-to-answer"
        )
    if args.suite != "work-precision" and args.quick:
        raise InputError(
            f"--quick: does not apply to the {args.suite} suite; allowed: with work-precision"
        )
    if (args.suite in ("jamming", "calibrate", "protocol", "control", "letter")
            and args.shapes is not None):  # fmt: skip
        raise InputError(f"--shapes: does not apply to the {args.suite} suite; allowed: with "
                         "critical or time-to-answer")  # fmt: skip
    if args.suite == "letter":
        from jamctl.bench import letter

        with staged_output(args.out, args.overwrite, "bench") as stage:
            res = letter.run(stage, args.quiet)
        print(json.dumps({"best": res["best"]}, indent=1))
        return 0
    if args.suite == "protocol":
        from jamctl.bench import protocol as bp

        with staged_output(args.out, args.overwrite, "bench") as stage:
            res = bp.run(stage, args.repeats, args.quiet)
        print(json.dumps(res, indent=1))
        return 0
    if args.suite == "control":
        from jamctl.bench import control as bctl

        with staged_output(args.out, args.overwrite, "bench") as stage:
            res = bctl.run(stage, args.repeats, args.quiet)
        print(json.dumps(res, indent=1))
        return 0
    if args.suite == "calibrate":
        from jamctl.bench import calibrate as bc

        with staged_output(args.out, args.overwrite, "bench") as stage:
            res = bc.run(stage, args.repeats, args.quiet)
        print(json.dumps(res, indent=1))
        return 0
    args.shapes = 200 if args.shapes is None else args.shapes
    if args.suite == "jamming":
        from jamctl.bench import jamming

        with staged_output(args.out, args.overwrite, "bench") as stage:
            res = jamming.run(stage, args.quiet)
        print(json.dumps(res, indent=1))
        return 0
    if args.suite == "work-precision":
        from jamctl.bench.workprecision import run_bench

        with staged_output(args.out, args.overwrite, "bench") as stage:
            res = run_bench(stage, args.quick, args.repeats, args.quiet)
        print(json.dumps(res, indent=1))
        return 0
    if args.suite == "time-to-answer":
        from jamctl.bench import startup

        v.number("--shapes", args.shapes, v.Range(2, 100000, integer=True))
        with staged_output(args.out, args.overwrite, "bench") as stage:
            res = startup.run(stage, max(args.repeats, 1), args.shapes)
            for f in stage.glob("cli_*"):
                import shutil

                shutil.rmtree(f)
            from jamctl.provenance import machine

            res["measured_on"] = machine()
            write_json(stage / "time_to_answer.json", res)
        print(json.dumps(res, indent=1))
        return 0
    from jamctl.bench.critical import bench_critical

    v.number("--shapes", args.shapes, v.Range(2, 100000, integer=True))
    res = bench_critical(args.shapes, args.repeats, quiet=args.quiet)
    from jamctl.provenance import machine

    res["measured_on"] = machine()
    with staged_output(args.out, args.overwrite, "bench") as stage:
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
            + ", ".join(f"{q} {x['max_rel_error']:.1e}" for q, x in e.items())
        )
    return 0


def _scenes(args) -> int:
    import shutil
    from pathlib import Path

    from jamctl.io.scene import bundled_scenes

    scenes = bundled_scenes()
    if args.action == "list":
        if args.name or args.dest:
            raise InputError(
                "scenes: list takes no arguments; allowed: jamctl scenes copy NAME DIR"
            )
        width = max(map(len, scenes))
        for name, (_, desc) in scenes.items():
            print(f"{name:<{width}}  {desc}")
        return 0
    if args.name not in scenes:
        raise InputError(
            f"scenes copy: {args.name!r} is not a bundled scene; allowed: jamctl scenes copy "
            f"NAME DIR with NAME one of {', '.join(scenes)}"
        )
    if not args.dest:
        raise InputError(f"scenes copy {args.name}: no DIR given; allowed: jamctl scenes copy "
                         f"{args.name} DIR (e.g. . for the current directory)")  # fmt: skip
    dest = Path(args.dest)
    if dest.exists() and not dest.is_dir():
        raise InputError(f"scenes copy: {dest}: is a file; allowed: a directory")
    target = dest / f"{args.name}.toml"
    if target.exists():
        raise InputError(f"scenes copy: {target}: exists; allowed: a directory without it")
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(scenes[args.name][0], target)
    print(f"jamctl: copied {args.name} to {target}", file=sys.stderr)
    return 0


COMMANDS = {
    "scenes": _scenes,
    "run": _run,
    "critical": _critical,
    "phase-diagram": _phase,
    "bench": _bench,
    "export": _export,
    "protocol": _protocol,
    "calibrate": _calibrate,
    "control": _control,
}


def _parse(argv: list[str]) -> argparse.Namespace:
    """Parse the command line; an unknown flag names its command's help and the nearest flag."""
    import difflib

    ap = _parser()
    args, extra = ap.parse_known_args(_join_negative_values(argv))
    if args.cmd is None:
        ap.print_help()
        ap.exit(0)
    if extra:
        sub = ap._subparsers._group_actions[0].choices[args.cmd]  # the command's parser
        flags = [o for a in sub._actions for o in a.option_strings if a.help != argparse.SUPPRESS]
        near = difflib.get_close_matches(extra[0].split("=")[0], flags, n=1)
        hint = f"; did you mean {near[0]}?" if near else ""
        sub.error(f"unrecognized argument {extra[0]}{hint}")
    return args


def _note_inputs(args) -> None:
    """The command's input files, which no ``--out`` may hold (see :mod:`jamctl.io.output`)."""
    files = [getattr(args, k, None) for k in ("scene", "uncertainty")]
    if any(f is not None for f in files):
        from jamctl.io.output import note_input

        for f in files:
            if isinstance(f, str):
                note_input(f)


def main(argv: list[str] | None = None) -> int:
    """The ``jamctl`` command line; returns the exit status. Every failure is one line on
    stderr: a :class:`JamctlError` with its own status, anything else (a bug) as an internal
    error, status 70, with the traceback under ``--debug`` or ``JAMCTL_DEBUG=1``."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        args = _parse(argv)
    except SystemExit as e:  # --help/--version (0) or a one-line usage error (2)
        return int(e.code or 0)
    debug = args.debug or os.environ.get(DEBUG_ENV, "").strip() not in ("", "0")
    interrupt.install()
    from jamctl.io.progress import setup_cli_logging

    setup_cli_logging(getattr(args, "quiet", False))
    t0 = time.perf_counter()
    try:
        _note_inputs(args)
        rc = interrupt.run_interruptible(lambda: COMMANDS[args.cmd](args))
        _say_where(args, rc, time.perf_counter() - t0)
        return rc
    except interrupt.Interrupted as e:
        print("jamctl: interrupted", file=sys.stderr)
        return e.exit_status
    except KeyboardInterrupt:
        print("jamctl: interrupted", file=sys.stderr)
        return 130
    except JamctlError as e:
        print(f"jamctl: {e.kind}: {_one_line(e)}", file=sys.stderr)
        return e.exit_status
    except Exception as e:  # a bug: one line, never a traceback unless asked for
        if debug:
            import traceback

            traceback.print_exc()
        print(
            f"jamctl: internal error: {type(e).__name__}: {_one_line(e)[:300]}; please report "
            f"it with the output of --debug",
            file=sys.stderr,
        )
        return EX_SOFTWARE


def _say_where(args, rc: int, seconds: float) -> None:
    """One line on stderr: where a command wrote its files and how long it took."""
    out = getattr(args, "out", None)
    if out is None or rc not in (0, 4) or getattr(args, "quiet", False):
        return
    from pathlib import Path

    from jamctl.io.output import MARKER

    target = Path(out)
    if (target / MARKER).is_file():
        files = sorted(p.name for p in target.iterdir() if p.is_file() and p.name != MARKER)
        shown = ", ".join(files[:6]) + (f" and {len(files) - 6} more" if len(files) > 6 else "")
        print(f"jamctl: wrote {target}/ ({shown}) in {seconds:.1f} s", file=sys.stderr)


def _one_line(e: Exception) -> str:
    return " ".join(str(e).split())


def run() -> None:
    """The ``jamctl`` command: :func:`main`, then exit without interpreter finalisation once the
    streams and logs are flushed. Every output is complete when ``main`` returns (files are
    written atomically); finalisation would only free memory, CasADi's graphs and integrators
    among it (~20 ms per command). Exceptions that escape ``main`` (bugs) exit as usual."""
    rc = main()
    import logging

    logging.shutdown()
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except BrokenPipeError:  # a reader that closed early (``| head``): nothing left to say
        pass
    os._exit(rc)


if __name__ == "__main__":
    run()
