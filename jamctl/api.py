"""The public Python API: what notebooks, users and the CLI call.

Each function runs one step of the pipeline scene -> model -> reduction -> solver -> result and
returns a result object (:mod:`jamctl.results`). Keyword overrides are the scene keys of the
``[parameters]`` and ``[solver]`` tables (``rg=0.5``, ``accuracy="fast"``, ``cells=128``); every
value passes the same validation as a scene file.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from jamctl import results
from jamctl.errors import InputError
from jamctl.letter import LETTER
from jamctl.model import equations
from jamctl.results import CaseResult, SimulationResult, load_result

if TYPE_CHECKING:
    from jamctl.io.scene import Scene
    from jamctl.results.jobs import (
        CalibrationResult,
        ControlResult,
        CriticalShear,
        ExportResult,
        JobResult,
        PhaseDiagram,
        ProtocolDesign,
    )


def __getattr__(name: str):
    """The jobs' result classes are reachable here too (``jamctl.api.CriticalShear``), loaded
    on first use by :mod:`jamctl.results`."""
    if name in results.JOB_RESULTS:
        return getattr(results, name)
    raise AttributeError(f"module 'jamctl.api' has no attribute {name!r}")


__all__ = [
    "LETTER",
    "run_scene",
    "load_scene",
    "simulate",
    "critical_shear",
    "phase_diagram",
    "design_protocol",
    "control",
    "export",
    "load_result",
    "CriticalShear",
    "JobResult",
    "PhaseDiagram",
    "ProtocolDesign",
    "ControlResult",
]


def load_scene(path: str | Path, overrides: dict[str, Any] | None = None, **keys: Any) -> Scene:
    """Read and validate a scene file, with overrides as ``--set``: keywords for
    ``[parameters]``/``[solver]`` keys (``rg=0.5, accuracy="fast"``) and ``overrides`` for
    any table's key by its dotted name (``{"protocol.level_max": 1.15}``) or as a nested
    mapping (``{"plant": {"noise": 0.02}}``). Values as in a scene file; from Python also
    tuples, NumPy arrays and NumPy scalars."""
    from jamctl.io.scene import load_scene as load_scene_file

    if overrides is not None and not isinstance(overrides, Mapping):
        raise InputError(f"load_scene: overrides: {type(overrides).__name__} is not allowed; "
                         'allowed: a mapping of dotted keys ({"loading.t_end": 600})')  # fmt: skip
    items = [*_dotted(overrides or {}), *keys.items()]
    return load_scene_file(path, [(k, _plain(x)) for k, x in items], label="keyword")


def _dotted(overrides: Mapping, prefix: str = "") -> list[tuple[str, Any]]:
    """``{"plant": {"noise": 0.02}}`` as ``[("plant.noise", 0.02)]`` (dotted keys as given)."""
    out = []
    for k, x in overrides.items():
        key = f"{prefix}{k}"
        out += _dotted(x, f"{key}.") if isinstance(x, Mapping) and x else [(key, x)]
    return out


def _plain(value: Any) -> Any:
    """A value from Python as TOML would give it: tuples and NumPy arrays as lists, NumPy
    scalars as Python numbers."""
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_plain(x) for x in value]
    return value


def simulate(
    scene: Scene | str | Path,
    *,
    model: str | None = None,
    orientation: str | None = None,
    quiet: bool = True,
    progress: Callable[[str, float], None] | None = None,
    force: bool = False,
) -> SimulationResult:
    """Integrate every case of a ``kind = "simulate"`` scene (IDAS) and return the result.

    ``model`` / ``orientation`` force a reduction (``homogeneous``/``layered``,
    ``planar``/``full``; refused if not exact). ``quiet=False`` prints the model choice and a
    progress line on a terminal; ``progress(label, t_hat)`` is called as each case advances.
    A job beyond the work bounds (:mod:`jamctl.io.bounds`) is refused unless ``force``."""
    from jamctl.discretise.reduction import cell_centres
    from jamctl.jobs.simulate import SUMMARY_KEYS, simulate_scene, steady_info
    from jamctl.solvers.jamming import jam_criterion

    if progress is not None and not callable(progress):
        raise InputError(f"simulate: progress: {progress!r} is not allowed; allowed: a function "
                         "progress(label, t_hat), or None")  # fmt: skip
    scene = _as_scene(scene)
    if scene.kind != "simulate":
        raise InputError(
            f"{scene.path}: kind: {scene.kind!r}; simulate needs "
            'kind = "simulate" (use critical_shear / design_protocol)'
        )
    choice, runs = simulate_scene(scene, model, orientation, quiet, progress, force)
    cases = []
    for case, setup, _tr, d, summ in runs:
        layered = choice.model == "layered"
        cases.append(
            CaseResult(
                label=case.label,
                t_hat=d["t"],
                level=d["level"],
                gamma=d["gamma"],
                shear_rate=d["shear_rate"],
                A_p=d["A_p"],
                tau_cr_ratio=d["tau_cr_ratio"],
                jammed_fraction=d["jammed_fraction"],
                A=equations.matrices(d["orientation"].mean(axis=1), setup.reduction),
                summary=summ,
                y=cell_centres(setup.cells) if layered else None,
                field_shear_rate=d["field_rate"] if layered else None,
                field_A_p=d["field_A_p"] if layered else None,
            )
        )
    from jamctl import provenance

    P = scene.parameters
    summary = {
        "scene": scene.name,
        "description": scene.description,
        "model": choice.model,
        "orientation": choice.orientation,
        "model_reason": choice.reason,
        "model_cells": runs[0][1].cells,
        "parameters": {k: P[k] for k in SUMMARY_KEYS},
        "solver": dict(scene.solver),
        "tau_cr_s": runs[0][1].tau_scale,
        "steady_state": steady_info(scene, runs[0][0].schedule.pre),
        "jam_criterion": jam_criterion(scene.solver),
        "cases": [r[4] for r in runs],
        "provenance": provenance.block(provenance.from_parameters(P), dict(scene.solver)),
    }
    return SimulationResult(
        scene=scene.name,
        description=scene.description,
        model=choice.model,
        orientation=choice.orientation,
        model_reason=choice.reason,
        cases=tuple(cases),
        summary=summary,
    )


def _as_scene(scene: Scene | str | Path) -> Scene:
    from jamctl.io.scene import Scene

    return scene if isinstance(scene, Scene) else load_scene(scene)


# ---- strain space ------------------------------------------------------------------------------


#: Keywords of the Eq. (5) model (scene keys of ``[parameters]``): its constants, lambda / psi /
#: eta given directly (``lam``, ``psi``, ``eta``) and the ``rate_magnitude`` convention.
SHAPE_KEYS = ("lambda_k", "psi_c", "psi_k", "eta_c", "eta_k", "lam", "psi", "eta", "rate_magnitude")


def shape_vector(where: str = "api", **keys) -> tuple:
    """The Eq. (5) shape vector from ``SHAPE_KEYS`` keywords, validated as scene keys (at
    r_g = 0, where every factor is admissible: the caller checks its own shapes with
    :mod:`jamctl.model.admissible`)."""
    from jamctl.io.settings import Parameters, check_direct

    bad = set(keys) - set(SHAPE_KEYS)
    if bad:
        raise InputError(f"{where}: {sorted(bad)[0]}: unknown; allowed: {', '.join(SHAPE_KEYS)}")
    P = Parameters.from_table({**Parameters.defaults(), "rg": 0.0, **keys}, where)
    check_direct(keys, where)
    return tuple(P.shape_vector())


def critical_shear(
    rg: float | Sequence[float],
    levels: Sequence[float] = (),
    *,
    mu_s: float = 0.38,
    normal_stress_coupling: bool = True,
    tol: float = 1e-12,
    method: str = "newton",
    sensitivities: bool = False,
    **model_keys,
) -> CriticalShear | tuple[CriticalShear, ...]:
    """tau_cr^max, tau_cr^min and gamma_cr(levels) of shape(s) ``rg`` (a tuple for a list).
    ``model_keys``: the Eq. (5) keys (``SHAPE_KEYS``, e.g. ``psi_c=0.9``). ``sensitivities``:
    add their exact derivatives in rg, mu_s and every Eq. (5) entry (implicit-function
    theorem, :mod:`jamctl.solvers.sensitivity`)."""
    from jamctl.io import validate as v
    from jamctl.jobs.critical_record import critical_record, make_record
    from jamctl.model import admissible
    from jamctl.results.jobs import CriticalShear, LevelTable, _reversal

    many = not np.isscalar(rg) and rg is not None
    if many and not isinstance(rg, (Sequence, np.ndarray)):  # a set has no order; None no rg
        raise InputError(f"rg: {rg!r} is not allowed; allowed: a number in (-1, 1) or a list")
    rgs = [v.number("rg", r, v.OPEN_UNIT) for r in (rg if many else [rg])]
    levels = [] if levels is None else [levels] if np.isscalar(levels) else list(levels)
    levels = v.distinct_levels("levels", [v.number("levels", lv, v.POSITIVE) for lv in levels])
    mu_s = v.number("mu_s", mu_s, v.POSITIVE)
    tol = v.number("tol", tol, v.Range(1e-14, 1e-2))
    normal_stress_coupling = v.boolean("normal_stress_coupling", normal_stress_coupling)
    v.choice("method", method, ("newton", "nlp"))
    shape = shape_vector("critical_shear", **model_keys)
    admissible.check_shapes(rgs, shape, "critical_shear")
    if many and method == "newton":  # shapes as a batch: every CasADi call mapped over them
        from jamctl.solvers.critical_batch import critical_records

        batch = critical_records(rgs, levels, mu_s, normal_stress_coupling, tol, shape)
        recs = [
            make_record(r, c, c["a_steady"], c["steady_eigenvalues"], mu_s, normal_stress_coupling)
            for r, c in zip(rgs, batch)
        ]
    else:
        recs = [
            critical_record(
                r,
                levels,
                mu_s,
                normal_stress_coupling,
                tol,
                method,
                reversal=_reversal(r, mu_s, normal_stress_coupling, tol, shape),
            )
            for r in rgs
        ]
    from jamctl import provenance

    prov = provenance.block(
        provenance.model(shape, mu_s, normal_stress_coupling),
        {"tol": tol, "method": method, "strain_integrator": "cvodes"},
    )
    for rec in recs:
        rec["provenance"] = prov
    if v.boolean("sensitivities", sensitivities):
        from jamctl.solvers.sensitivity import critical_sensitivities, q_vector

        for r, rec in zip(rgs, recs):
            q = q_vector(r, mu_s, normal_stress_coupling, shape)
            rec["sensitivities"] = critical_sensitivities(rec, q, levels)
    out = [
        CriticalShear(
            rg=r, tau_cr_max_ratio=rec["tau_cr_max_ratio"], gamma_at_max=rec["gamma_at_max"],
            tau_cr_min_ratio=rec["tau_cr_min_ratio"], gamma_at_min=rec["gamma_at_min"],
            tau_cr_0_ratio=rec["tau_cr_0_ratio"],
            gamma_cr=LevelTable({float(lv): rec["gamma_cr"][v.level_key(lv)] for lv in levels}),
            steady_A=np.array(rec["steady_A"]), steady_stable=rec["steady_stable"],
            normal_stress_coupling=normal_stress_coupling, mu_s=mu_s, record=rec, tol=tol,
            shape=shape, sensitivities=rec.get("sensitivities"))
        for r, rec in zip(rgs, recs)
    ]  # fmt: skip
    return tuple(out) if many else out[0]


def _job(kind: str, run: Callable[[Path], dict], cls: str = "JobResult") -> JobResult:
    """Run a file-writing job in a private folder and keep its files in memory, as the result
    class ``cls`` of :mod:`jamctl.results.jobs`."""
    from jamctl.results import jobs

    tmp = Path(tempfile.mkdtemp(prefix="jamctl-"))
    try:
        data = run(tmp)
        files = {
            p.name: p.read_bytes()
            for p in sorted(tmp.iterdir())
            if p.is_file() and p.name != ".jamctl-output"
        }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return getattr(jobs, cls)(kind=kind, data=data, files=files)


def phase_diagram(
    *,
    rg_min: float = 0.05,
    rg_max: float = 0.95,
    points: int = 46,
    level_min: float = 1.0,
    level_max: float = 1.3,
    level_points: int = 31,
    gamma0_max: float = 8.0,
    gamma0_points: int = 17,
    mu_s: float | None = None,
    normal_stress_coupling: bool | None = None,
    executor: str = "serial",
    scheduler: str | None = None,
    workers: int | None = None,
    quiet: bool = True,
    uncertainty: str | Path | Mapping | CalibrationResult | None = None,
    samples: int = 200,
    seed: int = 0,
    force: bool = False,
    **model_keys,
) -> PhaseDiagram:
    """Jam/flow phase diagram over (r_g, level) and the pre-shear threshold (CSV, PNG, JSON).
    ``model_keys``: the Eq. (5) keys (``SHAPE_KEYS``). ``uncertainty``: a ``calibration.json``
    or an ``[uncertainty]`` TOML file (or that table as a mapping, ``{"psi_c": [0.85, 0.02]}``,
    or the ``CalibrationResult`` of a fit):
    the boundary's band, linearised and by ``samples``
    draws (``phase_uncertainty.csv``/``.png``; :mod:`jamctl.solvers.uncertainty`). One model
    for the whole output: with a ``calibration.json`` the boundary is drawn with the fit's model
    (its pressure reading, mu_s and Eq. (5) constants, fitted ones at their values), and a
    keyword that contradicts it is refused; unset, ``mu_s`` is 0.38 and the coupling on."""
    from jamctl.io import bounds
    from jamctl.io import validate as v
    from jamctl.jobs.critical import phase_diagram as job
    from jamctl.model import admissible
    from jamctl.solvers.phase import Settings

    unc, own_keys = None, None
    samples = v.number("samples", samples, v.Range(10, 100000, integer=True))
    seed = v.number("seed", seed, v.Range(0, 2**31, integer=True))
    if uncertainty is not None:
        from jamctl.solvers.uncertainty import load

        bounds.count("phase_diagram", "samples", samples, 5000, "samples (--samples)",
                     v.boolean("force", force))  # fmt: skip
        unc = load(uncertainty)
        if unc.model is not None:
            mu_s, normal_stress_coupling, model_keys = _calibrated_model(
                unc, mu_s, normal_stress_coupling, model_keys
            )
        else:
            own_keys = dict(model_keys)  # the keywords given, before the spread's means
            mu_s, model_keys = _spread_means(unc, mu_s, model_keys)
    mu_s = 0.38 if mu_s is None else mu_s
    normal_stress_coupling = True if normal_stress_coupling is None else normal_stress_coupling
    a = v.phase_arguments(
        rg_min=rg_min,
        rg_max=rg_max,
        points=points,
        level_min=level_min,
        level_max=level_max,
        level_points=level_points,
        gamma0_max=gamma0_max,
        gamma0_points=gamma0_points,
        mu_s=mu_s,
        workers=workers,
    )
    bounds.phase_solves(
        a["points"],
        a["level_points"],
        a["gamma0_points"],
        "phase_diagram",
        "points, level_points or gamma0_points",
        v.boolean("force", force),
    )
    st = Settings(
        a["mu_s"],
        v.boolean("normal_stress_coupling", normal_stress_coupling),
        shape=shape_vector("phase_diagram", **model_keys),
    )
    where = "phase_diagram"
    if own_keys is not None:  # the keywords alone first: what fails after is the spread's means
        own = shape_vector("phase_diagram", **own_keys)
        admissible.check_range(a["rg_min"], a["rg_max"], own, where)
        where = f"{unc.source}: parameters: the mean is outside the admissible set"
    admissible.check_range(a["rg_min"], a["rg_max"], st.shape, where)
    v.choice("executor", executor, ("serial", "processes", "dask"))
    return _job(
        "phase_diagram",
        lambda out: job(
            out,
            a["rg_min"],
            a["rg_max"],
            a["points"],
            a["level_min"],
            a["level_max"],
            a["level_points"],
            a["gamma0_max"],
            a["gamma0_points"],
            st,
            executor,
            scheduler,
            a["workers"],
            quiet,
            unc,
            samples,
            seed,
        ),
        "PhaseDiagram",
    )


def run_scene(
    scene: Scene | str | Path,
    *,
    model: str | None = None,
    orientation: str | None = None,
    quiet: bool = True,
    force: bool = False,
):
    """Run a scene of any kind, as ``jamctl run`` does: a ``SimulationResult`` (simulate), a
    ``ProtocolDesign`` (protocol), a ``CalibrationResult`` (calibrate) or a ``JobResult`` with
    Figs. 2-3 and the Letter comparison (critical). ``model``, ``orientation`` and ``force``
    apply to simulations only."""
    scene = _as_scene(scene)
    if scene.kind == "simulate":
        return simulate(scene, model=model, orientation=orientation, quiet=quiet, force=force)
    for key, val in (("model", model), ("orientation", orientation), ("force", force or None)):
        if val is not None:
            raise InputError(
                f'{scene.path}: {key}: does not apply to a kind = "{scene.kind}" scene; allowed: '
                'only with kind = "simulate"'
            )
    if scene.kind == "protocol":
        return design_protocol(scene, quiet=quiet)
    if scene.kind == "calibrate":
        return calibrate(scene, quiet=quiet)
    if scene.kind == "control":
        return control(scene, quiet=quiet)
    from jamctl.jobs.critical import run_critical_scene

    return _job("critical", lambda out: run_critical_scene(scene, out, quiet=quiet))


def _calibrated_model(unc, mu_s, coupling, model_keys: dict):
    """``(mu_s, coupling, Eq. 5 keys)`` of a calibration's model, refusing given values that
    contradict it (one model per output)."""
    m = unc.model
    fitted = dict(zip(unc.names, unc.mean.tolist()))
    given = {("lam" if k == "lambda" else k): v for k, v in m["eq5_given_directly"].items()
             if v is not None}  # fmt: skip
    theirs = {**m["eq5_constants"], **given, "rate_magnitude": m["rate_magnitude"], **fitted}
    theirs_mu = fitted.get("mu_s", m["mu_s"])
    wanted = {"mu_s": (mu_s, theirs_mu),
              "normal_stress_coupling": (coupling, m["normal_stress_coupling"]),
              **{k: (val, theirs.get(k)) for k, val in model_keys.items()}}  # fmt: skip
    for key, (mine, cal) in wanted.items():
        if mine is not None and mine != cal:
            raise InputError(
                f"phase_diagram: {key}: {mine!r} contradicts the calibration's {cal!r} "
                f"({unc.source}); allowed: the calibration's model (leave it unset), so that "
                "boundary and band come from one model"
            )
    keys = {k: v for k, v in theirs.items() if k not in ("mu_s",) and k in SHAPE_KEYS}
    return theirs_mu, m["normal_stress_coupling"], keys


def _spread_means(unc, mu_s, model_keys: dict):
    """``(mu_s, Eq. 5 keys)`` with an ``[uncertainty]`` table's means as the parameters' values
    (the boundary was drawn with the printed constants, the band around the means), refusing a
    given value that differs (one model per output)."""
    keys = dict(model_keys)
    for name, mean in zip(unc.names, unc.mean.tolist()):
        mine = mu_s if name == "mu_s" else keys.get(name)
        if mine is not None and mine != mean:
            raise InputError(
                f"phase_diagram: {name}: {mine!r} contradicts the uncertainty's mean {mean!r} "
                f"({unc.source}); allowed: the mean (or leave it unset), so that boundary and "
                "band come from one model"
            )
        if name == "mu_s":
            mu_s = mean
        else:
            keys[name] = mean
    return mu_s, keys


def design_protocol(
    scene: Scene | str | Path, *, method: str | None = None, quiet: bool = True,
    force: bool = False,
) -> ProtocolDesign:  # fmt: skip
    """Design and verify a traction protocol for a ``kind = "protocol"`` scene. ``force``: a
    robust design beyond the scenario bound."""
    from jamctl.io import validate as v
    from jamctl.solvers.protocol import run_protocol

    force = v.boolean("force", force)
    scene = _as_scene(scene)
    if scene.kind != "protocol":
        raise InputError(
            f'{scene.path}: kind: {scene.kind!r}; design_protocol needs kind = "protocol"'
        )
    return _job(
        "protocol", lambda out: run_protocol(scene, out, method, quiet, force), "ProtocolDesign"
    )


def control(
    scene: Scene | str | Path,
    *,
    plants: int | None = None,
    codegen: bool = False,
    executor: str = "serial",
    workers: int | None = None,
    scheduler: str | None = None,
    quiet: bool = True,
    force: bool = False,
) -> ControlResult:
    """Run the closed loop of a ``kind = "control"`` scene: NMPC with MHE (or an EKF, or the
    true state) on the scene's plant, and the open-loop designs on the same plant
    (``control.json``, ``control.csv``, ``control.png``). ``plants``: also N plants drawn from
    ``[plant.spread]`` (``plants.csv``), through the sweep ``executor``; ``codegen``: the
    controller's and estimator's NLP functions as compiled C as well, checked against the
    interpreted moves; ``force``: more than 200 plants."""
    from jamctl.io import validate as v
    from jamctl.solvers.control.job import run_control

    force = v.boolean("force", force)
    codegen = v.boolean("codegen", codegen)
    if plants is not None:
        plants = v.number("plants", plants, v.COUNT)
    v.choice("executor", executor, ("serial", "processes", "dask"))
    from jamctl.solvers.sweep import check_workers

    check_workers(workers)
    scene = _as_scene(scene)
    if scene.kind != "control":
        raise InputError(f'{scene.path}: kind: {scene.kind!r}; control needs kind = "control"')
    return _job(
        "control",
        lambda out: run_control(scene, out, plants, codegen, executor, workers, scheduler,
                                quiet, force),
        "ControlResult",
    )  # fmt: skip


def calibrate(
    scene: Scene | str | Path,
    *,
    executor: str = "serial",
    workers: int | None = None,
    scheduler: str | None = None,
    quiet: bool = True,
    data: Sequence[Mapping[str, Any]] | None = None,
    force: bool = False,
    figure: bool = True,
) -> CalibrationResult:
    """Fit the model to the data of a ``kind = "calibrate"`` scene (``data`` is
    ``calibration.json``; files: ``residuals.csv``, ``fit.png``, ``fitted.toml``). Starts run
    through the sweep ``executor`` (serial, processes, dask). ``data``: the data sets from
    Python instead of the scene's ``[[data]]``, each a mapping as a ``[[data]]`` table with its
    columns as sequences, e.g. ``{"kind": "critical_curve", "rg": 0.6, "gamma": g,
    "tau_cr_ratio": y}`` (``sigma`` optional: without it every point weighs 1). ``force``: more
    starts than the work bound (64). ``figure=False``: no ``fit.png`` (matplotlib is then never
    imported: measured, the figure is about half of a small fit's wall time)."""
    import dataclasses

    from jamctl.io import validate as v
    from jamctl.jobs.calibrate import run_calibration

    scene = _as_scene(scene)
    if scene.kind != "calibrate":
        raise InputError(f'{scene.path}: kind: {scene.kind!r}; calibrate needs kind = "calibrate"')
    if data is not None:
        listed = isinstance(data, Sequence) and not isinstance(data, (str, bytes))
        if not listed or not all(isinstance(d, Mapping) for d in data):
            raise InputError("calibrate: data: allowed: a list of mappings (one per data set)")
        scene = dataclasses.replace(scene, data=[dict(d) for d in data])
    v.choice("executor", executor, ("serial", "processes", "dask"))
    return _job(
        "calibrate",
        lambda out: run_calibration(
            scene,
            out,
            executor,
            workers,
            scheduler,
            quiet,
            v.boolean("force", force),
            v.boolean("figure", figure),
        ),  # fmt: skip
        "CalibrationResult",
    )


def export(
    scene: Scene | str | Path,
    out: str | Path | None = None,
    *,
    formats: Sequence[str] = ("casadi", "c"),
    check: bool = False,
    model: str | None = None,
    orientation: str | None = None,
    force: bool = False,
    compile: str = "O2",
) -> ExportResult:
    """Export the model's functions and exact Jacobians (CasADi files, C, manifest); written
    to ``out`` when given (``data`` is the manifest). ``force``: beyond the cell bound of
    ``jamctl run``. ``compile``: the C compiler's optimisation level for the library the check
    and your calls load (``"O2"``, ``"O1"``, ``"O0"``), or ``"off"`` (the C source only)."""
    from jamctl.io import validate as v
    from jamctl.io.export import COMPILE, FORMATS, run_export

    scene = _as_scene(scene)
    check, force = v.boolean("check", check), v.boolean("force", force)
    level = v.choice("compile", compile, COMPILE)
    if isinstance(formats, str):  # "casadi" or "casadi,c", as the flag takes it
        formats = [f.strip() for f in formats.split(",")]
    if not isinstance(formats, Sequence):
        raise InputError(f"export: formats: {formats!r} is not allowed; allowed: a list of "
                         f"{', '.join(FORMATS)}")  # fmt: skip
    bad = [f for f in formats if f not in FORMATS] or ([] if formats else ["(none)"])
    if bad:
        raise InputError(f"export: formats: {bad[0]!r}; allowed: {', '.join(FORMATS)}")
    res = _job(
        "export",
        lambda d: run_export(scene, d, list(formats), check, model, orientation, force, level),
        "ExportResult",
    )
    if out is not None:
        res.save(out)
    return res
