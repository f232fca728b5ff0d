"""Sphinx extension: the reference pages generated from jamctl itself, so they cannot drift.

* ``reference/_generated/scene_keys.md``: every typed scene key from the settings dataclasses
  (``jamctl.io.settings``): its default, its allowed values (the same objects validation uses)
  and its field documentation;
* ``reference/_generated/cli.md``: every command's ``--help``, from the CLI's own parser;
* ``gallery/*.ipynb``: the notebooks, copied from ``notebooks/`` (executed by myst-nb).
"""

from __future__ import annotations

import json
import shutil
from dataclasses import fields
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _allowed(allowed) -> str:
    from jamctl.io import validate as v

    if isinstance(allowed, v.Range):
        return allowed.words()
    if allowed is bool:
        return "true or false"
    if isinstance(allowed, tuple):
        return ", ".join(f"`{a}`" for a in allowed)
    doc = (allowed.__doc__ or "").strip().splitlines()
    return doc[0] if doc else "see the description"


def _default(value) -> str:
    if value is None:
        return "unset"
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    if isinstance(value, str):
        return f'`"{value}"`'
    return f"`{value!r}`"


def scene_keys() -> str:
    from jamctl.io.control_settings import ControlSettings, EstimatorSettings
    from jamctl.io.settings import InitialState, Parameters, ProtocolSettings, SolverSettings

    out = ["# Scene keys (generated)", "",
           "Generated from the typed settings that validate every scene, `--set` and API "
           "keyword: the allowed values are the ones checked.", ""]  # fmt: skip
    for cls in (Parameters, SolverSettings, InitialState, ProtocolSettings, ControlSettings,
                EstimatorSettings):  # fmt: skip
        out += [f"## `[{cls.TABLE}]`", "", (cls.__doc__ or "").strip().replace("``", "`"), "",
                "| key | default | allowed | meaning |", "| --- | --- | --- | --- |"]  # fmt: skip
        for f in fields(cls):
            meaning = f.metadata["doc"].replace("|", "\\|")
            out.append(f"| `{f.name}` | {_default(f.default)} | "
                       f"{_allowed(f.metadata['allowed'])} | {meaning} |")  # fmt: skip
        out.append("")
    return "\n".join(out) + "\n"


def cli() -> str:
    from jamctl.cli import _parser

    ap = _parser()
    sub = ap._subparsers._group_actions[0].choices
    out = ["# Command line (generated)", "",
           "Generated from the parser of the `jamctl` command: exactly what `--help` prints.", "",
           "## `jamctl`", "", "```text", ap.format_help().rstrip(), "```", ""]  # fmt: skip
    for name, p in sub.items():
        out += [f"## `jamctl {name}`", "", "```text", p.format_help().rstrip(), "```", ""]
    return "\n".join(out) + "\n"


def _fmt(x) -> str:
    if isinstance(x, bool) or x is None:
        return str(x).lower()
    if isinstance(x, float):
        return f"{x:.4g}"
    if isinstance(x, (list, tuple)) and all(isinstance(v, (int, float)) for v in x) and x:
        return " / ".join(f"{v:.3g}" for v in x)
    return str(x).replace("|", "\\|")


def _flat(d: dict, prefix: str = "", depth: int = 2) -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and depth > 1:
            out.update(_flat(v, f"{key}.", depth - 1))
        elif not isinstance(v, (dict, list)) or (
            isinstance(v, list) and len(v) <= 4 and all(isinstance(x, (int, float)) for x in v)
        ):
            out[key] = v
    return out


def benchmarks(folder: Path) -> str:
    """Tables of the ``jamctl bench`` output files committed in ``folder`` (each dated, with
    its machine and versions): every entry with its scalar results, as measured."""
    out = ["# Measured benchmarks (generated)", "",
           "Generated from the JSON files that `jamctl bench` wrote (committed under "
           "`docs/_data/bench/`); nothing here is typed by hand. Ratios carry over between "
           "machines better than absolute times.", ""]  # fmt: skip
    for path in sorted(folder.glob("*.json")):
        doc = json.loads(path.read_text())
        m = doc.get("measured_on", {})
        out += [f"## `{path.name}`", "",
                f"Measured {m.get('date', '(no date)')} on {m.get('machine', '?')} "
                f"({m.get('processor', '')}), jamctl {m.get('jamctl', '?')}, CasADi "
                f"{m.get('casadi', '?')}, NumPy {m.get('numpy', '?')}, SciPy "
                f"{m.get('scipy', '?')}, Python {m.get('python', '?')}.", ""]  # fmt: skip
        top = {k: v for k, v in doc.items() if k != "measured_on"}
        scalars = {k: v for k, v in _flat(top, depth=1).items()}
        rows = {k: _flat(v) for k, v in top.items() if isinstance(v, dict) and _flat(v)}
        if scalars:
            out += ["| setting | value |", "| --- | --- |"]
            out += [f"| `{k}` | {_fmt(v)} |" for k, v in scalars.items()]
            out.append("")
        for name, row in rows.items():
            out += [f"### `{name}`", "", "| quantity | value |", "| --- | --- |"]
            out += [f"| `{k}` | {_fmt(v)} |" for k, v in row.items()]
            out.append("")
        for name, seq in top.items():  # a list of records (e.g. a cost curve): one table
            if isinstance(seq, list) and seq and all(isinstance(r, dict) for r in seq):
                cols = list(dict.fromkeys(k for r in seq for k in _flat(r)))
                out += [f"### `{name}`", "", "| " + " | ".join(f"`{c}`" for c in cols) + " |",
                        "|" + " --- |" * len(cols)]  # fmt: skip
                out += ["| " + " | ".join(_fmt(_flat(r).get(c, "")) for c in cols) + " |"
                        for r in seq]  # fmt: skip
                out.append("")
    return "\n".join(out) + "\n"


def _measured(doc: dict, command: str) -> str:
    """Which command measured a bench file, when, where and with which versions."""
    m = doc["measured_on"]
    return (
        f"`jamctl bench {command}`, measured {m['date'][:10]} on {m['machine']}, jamctl "
        f"{m['jamctl']}, CasADi {m['casadi']}, NumPy {m['numpy']}, SciPy {m['scipy']}"
    )


def _ratio(r: dict, key: str) -> str:
    """A ratio of medians with the quartiles of the per-pair ratios."""
    q = r["ratio_pair_quartiles"]
    return f"{r[key]:.2f} (pairs {q[0]:.2f}–{q[2]:.2f})"


PROTOCOL_RUNS = {
    "robust_5": "robust scene: 5 shapes and 4 midpoints, each verified",
    "nominal": "nominal design of the robust scene",
    "least_work": "`protocol_least_work`",
    "robust_1": "robust design of the nominal shape alone",
}


def _aim(a: str) -> str:
    return a.replace("<=", "≤").replace(">=", "≥")


def _solver(s: dict) -> str:
    method = s["method"].replace("-", " ")
    return f"{method}, {s['intervals']} intervals, {s['iterations']} IPOPT iterations"


def _e(x: float, digits: int = 1) -> str:
    """1e-07 as a reader writes it: 1e-7."""
    return f"{x:.{digits}e}".replace("e-0", "e-").replace("e+0", "e")


def protocol_table(path: Path) -> str:
    """The optimisation jobs from ``jamctl bench protocol``'s file: whole processes in
    alternated pairs, and the cost against the number of scenarios."""
    doc = json.loads(path.read_text())
    out = [_measured(doc, "protocol") + f"; whole processes of `jamctl protocol`, medians of "
           f"{doc['repeats']} alternated pairs:", "",
           "| comparison | jamctl | against | ratio (pair quartiles) | aim |",
           "| --- | --- | --- | --- | --- |"]  # fmt: skip
    for r in doc.values():
        if isinstance(r, dict) and "numerator" in r:
            a, b = r["numerator"], r["denominator"]
            out.append(
                f"| {PROTOCOL_RUNS[a]} ({_solver(r['solver'][a])}) / {PROTOCOL_RUNS[b]} "
                f"({_solver(r['solver'][b])}) | {r['numerator_s']:.2f} s | "
                f"{r['denominator_s']:.2f} s | {_ratio(r, 'ratio')} | {_aim(r['aim'])} |"
            )
    curve = doc["scenario_curve"]
    parts = [f"{c['wall_s']:.2f} s for {c['scenarios']} ({c['iterations']} iterations, "
             f"{c['ipopt_s']:.2f} s in IPOPT)" for c in curve]  # fmt: skip
    last = curve[-1]
    out += ["", "The cost against the number of scenarios (shapes spread over the robust "
            "scene's range, one run each): " + "; ".join(parts) + f". {last['scenarios']} "
            f"scenarios cost {last['over_5_scenarios']:.2f} times five (aim "
            f"{_aim(doc['twenty_over_five']['aim'])})."]  # fmt: skip
    return "\n".join(out) + "\n"


def calibrate_table(path: Path) -> str:
    """Calibration from ``jamctl bench calibrate``'s file: whole processes against the
    standalone script at both ends of a Fig. 2-sized data set, then the fits in process."""
    doc = json.loads(path.read_text())
    wp = doc["whole_process"]
    out = [_measured(doc, "calibrate") + f"; whole processes, medians of {doc['repeats']} "
           "alternated pairs (time, and the script's time over jamctl's):", "",
           "| data set | standalone script | `jamctl calibrate` (CLI, with fit.png) | "
           "`jamctl.calibrate(figure=False)` |", "| --- | --- | --- | --- |"]  # fmt: skip
    aims = ""
    for size in ("small", "large"):
        r = wp[size]
        cli, api = r["cli_with_figure"], r["api_without_figure"]
        aims = f"{_aim(cli['aim'])} for the CLI, {_aim(api['aim'])} for the API"
        out.append(
            f"| {r['problem']} | {r['peer']}: {cli['scipy_s']:.2f} s | {cli['jamctl_s']:.2f} s: "
            f"{_ratio(cli, 'ratio_scipy_over_jamctl')} | {api['jamctl_s']:.2f} s: "
            f"{_ratio(api, 'ratio_scipy_over_jamctl')} |"
        )
    ls = next(v for k, v in doc.items() if k.startswith("scipy_least_squares"))
    ts = doc["time_series"]
    tsp = next(v for k, v in ts.items() if k.startswith("scipy_least_squares"))
    out += ["", f"Aims: {aims}. In process, where imports and figures are not counted: "
            f"{doc['problem']}: jamctl {doc['jamctl']['median_s']:.2f} s "
            f"({doc['jamctl']['iterations']} iterations) against `least_squares` "
            f"{ls['median_s']:.2f} s ({ls['ratio_scipy_over_jamctl']:.1f}×, costs equal to "
            f"{_e(abs(ls['cost_rel_diff_vs_jamctl']), 0)}); {ts['problem']}: jamctl "
            f"{ts['jamctl']['median_s']:.2f} s against {tsp['median_s']:.2f} s "
            f"({tsp['ratio_scipy_over_jamctl']:.1f}×)."]  # fmt: skip
    return "\n".join(out) + "\n"


def peers_table(path: Path) -> str:
    """Simulations against standalone peers from ``jamctl bench time-to-answer``'s file: per
    case and jamctl tolerance, the peer at its loosest tolerance at least as accurate."""
    doc = json.loads(path.read_text())
    cs, cb = doc["critical_startup"], doc["critical_batch"]
    out = [_measured(doc, "time-to-answer") + f"; whole processes, medians of {doc['repeats']} "
           "alternated pairs:", "",
           "| case | jamctl | standalone peer | ratio (pair quartiles) |",
           "| --- | --- | --- | --- |",
           f"| start-up: `jamctl critical`, one shape | {cs['jamctl_critical_s']:.2f} s | "
           f"`import casadi, numpy`: {cs['import_casadi_numpy_s']:.2f} s | jamctl / import "
           f"{_ratio(cs, 'ratio_jamctl_over_import')}, aim {_aim(cs['aim'])} |",
           f"| {cb['shapes']} shapes, τ_cr^max, its strain and γ_cr | {cb['jamctl_s']:.2f} s | "
           f"SciPy script {cb['scipy_s']:.2f} s (τ_cr^max equal to "
           f"{_e(cb['max_rel_diff_tau_cr_max'], 0)}) | {_ratio(cb, 'ratio_scipy_over_jamctl')}, "
           f"aim {_aim(cb['aim'])} |"]  # fmt: skip
    names = {"band_256": "layered band, 256 cells", "fig4_case": "Fig. 4 case, homogeneous"}
    for case, label in names.items():
        c = doc[case]
        for key, r in c.items():
            if key.startswith("jamctl_reltol_") and "scipy_dop853_rtol" in r:
                out.append(
                    f"| {label}, γ at t̂ = {c['t_check']:g} | reltol {key[14:]}: "
                    f"{r['jamctl_api_s']:.2f} s, error {_e(r['error_jamctl'])} | DOP853 rtol "
                    f"{r['scipy_dop853_rtol']}: {r['scipy_dop853_s']:.2f} s, error "
                    f"{_e(r['error_scipy'])} | {_ratio(r, 'ratio_scipy_over_jamctl')} |"
                )
    out += ["", "Errors are against the peer at rtol 1e-12; the band and Fig. 4 times are "
            "jamctl's API in a fresh process (aim ≥ 2 at jamctl's default reltol 1e-8 and at "
            "1e-10)."]  # fmt: skip
    return "\n".join(out) + "\n"


def presets_table(path: Path) -> str:
    """The accuracy presets from the work-precision study's file: settings, errors against the
    study's references and median wall times."""
    doc = json.loads(path.read_text())
    pre = doc["presets"]
    out = [_measured(doc, "work-precision") + f"; medians of {doc['repeats']} runs, reading the "
           "scene included:", "",
           "| preset | IDAS reltol / abstol | output_dt | cells (layered) | strain tol | error "
           "t̂_jam (Fig. 4, 1.1) | error γ_jam | error γ(t̂ = "
           f"{pre[0]['band_t_hat']:g}), band scene | error τ_cr^max | wall: Fig. 4 case / band "
           "/ τ_cr^max |", "|" + " --- |" * 10]  # fmt: skip
    for r in pre:
        out.append(
            f"| {r['preset']} | {_e(r['reltol'], 0)} / {_e(r['abstol'], 0)} | "
            f"{r['output_dt']:g} | {r['cells']} | {_e(r['strain_tol'], 0)} | "
            f"{_e(r['error_t_jam'])} | {_e(r['error_gamma_jam'])} | {_e(r['error_band_gamma'])} | "
            f"{_e(r['error_tau_cr_max'])} | {r['fig4_case_s']:.3f} s / {r['band_s']:.3f} s / "
            f"{1e3 * r['tau_cr_max_s']:.1f} ms |"
        )
    out += ["", "Errors are absolute, against references in the same run: IDAS at reltol 1e-12 "
            f"for t̂_jam and γ_jam, {pre[0]['band_reference_cells']} cells at reltol 1e-11 for "
            "the band, strain tolerance 1e-14 for τ_cr^max."]  # fmt: skip
    return "\n".join(out) + "\n"


def control_table(path: Path) -> str:
    """The closed loop's cost per sample from ``jamctl bench control``'s file: per scene,
    interpreted and generated decisions against the plant's sample (medians over alternated
    runs; ratios: median and quartiles of the per-run ratios)."""
    doc = json.loads(path.read_text())
    out = [_measured(doc, "control") + f" ({doc['repeats']} interpreted and {doc['repeats']} "
           "generated runs alternated; medians over each run's samples, then over the runs):",
           "",
           "| scene (plant) | decision | controller | estimator | whole decision | plant's "
           "sample | decision / plant sample |", "|" + " --- |" * 7]  # fmt: skip
    for key, sc in doc.items():
        if not isinstance(sc, dict) or "interpreted" not in sc:
            continue
        plant = sc["plant_model"] + (f", {sc['plant_cells']} cells" if sc["plant_cells"] > 1
                                     else "")  # fmt: skip
        for kind in ("interpreted", "generated"):
            r = sc[kind]
            q = r["decision_over_plant_sample"]
            out.append(
                f"| `{key}` ({plant}) | {kind} | {r['controller_s']:.2g} s | "
                f"{r['estimator_s']:.2g} s | {r['decision_s']:.2g} s | "
                f"{r['plant_sample_s']:.2g} s | {q[1]:.2f} ({q[0]:.2f}–{q[2]:.2f}) |"
            )
    out.append("")
    for key, sc in doc.items():
        if isinstance(sc, dict) and "speed_up" in sc:
            q = sc["speed_up"]
            out.append(
                f"- `{key}`: generated code {q[1]:.2f}× faster per decision "
                f"({q[0]:.2f}–{q[2]:.2f}), the moves equal to "
                f"{_e(sc['max_move_difference'])} (`{sc['codegen_flags']}`)."
            )
    return "\n".join(out) + "\n"


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.exists() or path.read_text() != text:  # unchanged files keep Sphinx's cache
        path.write_text(text)


def generate(app) -> None:
    src = Path(app.srcdir)
    _write(src / "reference" / "_generated" / "scene_keys.md", scene_keys())
    _write(src / "reference" / "_generated" / "cli.md", cli())
    _write(src / "reference" / "_generated" / "benchmarks.md",
           benchmarks(src / "_data" / "bench"))  # fmt: skip
    bench = src / "_data" / "bench"
    for name, table, file in (("control", control_table, "bench_control.json"),
                              ("protocol", protocol_table, "bench_protocol.json"),
                              ("calibrate", calibrate_table, "bench_calibrate.json"),
                              ("peers", peers_table, "time_to_answer.json"),
                              ("presets", presets_table, "work_precision.json")):  # fmt: skip
        _write(src / "_generated" / f"{name}_bench.md", table(bench / file))
    gallery = src / "gallery"
    gallery.mkdir(exist_ok=True)
    for nb in sorted((ROOT / "notebooks").glob("*.ipynb")):
        if not (gallery / nb.name).exists() or (gallery / nb.name).read_bytes() != nb.read_bytes():
            shutil.copy(nb, gallery / nb.name)


def setup(app):
    app.connect("builder-inited", generate)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
