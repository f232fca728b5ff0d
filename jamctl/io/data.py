"""Data and settings of a ``kind = "calibrate"`` scene, validated into a fit problem.

``[calibrate.free]``: ``name = [lower, start, upper]`` for names of
:data:`jamctl.solvers.calibration.FITTABLE`; ``[calibrate]``: ``starts`` (multi-start count,
default 1: the given start), ``absolute_sigma`` (default false), ``seed``. ``[[data]]`` sets:

* ``kind = "critical_curve"``: CSV ``file`` (relative to the scene) with columns ``gamma,
  tau_cr_ratio`` and optional ``rg``, ``sigma`` (else the set's ``rg`` and ``sigma`` keys); or
  the columns given inline, as lists (``gamma = [...]``, ``tau_cr_ratio = [...]``: TOML arrays
  or, from Python, any sequence). Without a sigma the points weigh 1 and the variance is
  estimated from the residuals (as ``scipy.optimize.curve_fit``);
* ``kind = "orientation_curve"``: columns ``gamma, A_p_ratio`` (same optional columns), or the
  steady state: columns ``rg, A_xx, A_yy, A_xy`` (steady shear in +x; optional ``sigma``);
* ``kind = "targets"``: inline ``name = [value, tolerance]`` for ``tau_cr_max_ratio``,
  ``tau_cr_min_ratio`` and ``gamma_cr.LEVEL``, at the set's ``rg``; and ``argmax_rg =
  [value, [shapes]]``, a check (evaluated at the optimum, reported, not fitted: discrete);
* ``kind = "time_series"``: columns ``t_hat`` and ``shear_rate`` or ``gamma`` (optional
  ``sigma``) of a homogeneous run: a reversal at t_hat = 0 from steady shear at ``-level`` to
  ``level`` (the set's keys ``level`` and ``rg``; the scene's beta).

Every problem is a one-line error naming the file or key and what is allowed.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from jamctl.errors import InputError
from jamctl.io import validate as v
from jamctl.io.output import note_input
from jamctl.solvers.calibration import (
    FITTABLE,
    STEADY,
    Check,
    Problem,
    Series,
    Target,
    TimeSeries,
)

CURVES = {"critical_curve": "tau_cr_ratio", "orientation_curve": "A_p_ratio"}
DATA_KINDS = (*CURVES, "targets", "time_series")
OPTIONS = {"free", "starts", "absolute_sigma", "seed"}
MAX_POINTS = 200000


def problem_from_scene(scene) -> tuple[Problem, dict]:
    """The fit problem of a calibrate scene and its options ``{starts, seed}``."""
    where = str(scene.path)
    cal = scene.calibrate
    unknown = sorted(set(cal) - OPTIONS)
    if unknown:
        raise InputError(
            f"{where}: calibrate.{unknown[0]}: unknown; allowed: {', '.join(sorted(OPTIONS))}"
        )
    free = cal.get("free")
    if not isinstance(free, dict) or not free:
        raise InputError(
            f"{where}: calibrate.free: required, name = [lower, start, upper]; allowed names: "
            + ", ".join(FITTABLE)
        )
    names, lo, st, hi = [], [], [], []
    for name, b in free.items():
        key = f"calibrate.free.{name}"
        if name not in FITTABLE:
            raise InputError(f"{where}: {key}: unknown; allowed: {', '.join(FITTABLE)}")
        if not (isinstance(b, list) and len(b) == 3):
            raise InputError(f"{where}: {key}: allowed: [lower, start, upper]")
        allowed = _field_range(name)
        a, s0, c = (v.number(f"{key}[{i}]", x, allowed, where) for i, x in enumerate(b))
        if not a <= s0 <= c or a == c:
            raise InputError(
                f"{where}: {key}: {b}; allowed: lower <= start <= upper, lower < upper"
            )
        names.append(name)
        lo.append(a)
        st.append(s0)
        hi.append(c)
    starts = v.number("calibrate.starts", cal.get("starts", 1), v.Range(1, 1000, integer=True),
                      where)  # fmt: skip
    seed = v.number("calibrate.seed", cal.get("seed", 0), v.Range(0, 2**31, integer=True), where)
    absolute = v.boolean("calibrate.absolute_sigma", cal.get("absolute_sigma", False), where)
    P = scene.parameters
    q0 = np.r_[P["rg"], P["mu_s"], 1.0 if P["normal_stress_coupling"] else 0.0, P.shape_vector()]
    series, targets, runs, checks = [], [], [], []
    if not scene.data:
        raise InputError(f"{where}: data: at least one [[data]] set is required")
    for k, d in enumerate(scene.data):
        if d.get("kind") == "time_series":
            runs.append(_time_series(scene, k, d))
            continue
        if d.get("kind") == "targets" and "argmax_rg" in d:
            d = dict(d)
            checks.append(_argmax(where, f"data[{k}]", d.pop("argmax_rg")))
            if set(d) <= {"kind", "rg", "label"}:
                continue
        s, t = _data_set(scene, k, d)
        series += s
        targets += t
    prob = Problem(tuple(names), np.array(lo), np.array(hi), np.array(st), q0, series, targets,
                   absolute, runs, np.array([P["mu_1"], P["H_over_d"]]), P["beta"],
                   checks)  # fmt: skip
    if not runs and {"mu_1", "H_over_d"} & set(names):
        raise InputError(
            f"{where}: calibrate.free: mu_1 and H_over_d enter time series only; allowed: "
            'with a [[data]] set of kind = "time_series"'
        )
    _check_box(where, prob)
    unweighted = [x.label for x in (*prob.series, *prob.runs) if not x.weighted]
    if absolute and unweighted:
        raise InputError(
            f"{where}: calibrate.absolute_sigma: true, but {unweighted[0]} has no sigma; allowed: "
            "absolute sigmas only with a sigma for every point (else leave it false)"
        )
    if prob.n_points < len(names):
        raise InputError(
            f"{where}: data: {prob.n_points} points for {len(names)} free parameters; allowed: "
            "at least as many points as free parameters (more for intervals)"
        )
    return prob, {"starts": int(starts), "seed": int(seed)}


def _field_range(name: str) -> v.Range:
    """The allowed range of a fittable parameter: its scene key's (one source of truth)."""
    from jamctl.io.settings import Parameters

    allowed = Parameters.allowed(name)
    if isinstance(allowed, v.Range):
        return allowed
    return {"lam": v.Range(-1, 1), "psi": v.NON_NEGATIVE, "eta": v.Range(0, 1, False, True)}[name]


def _check_box(where: str, prob: Problem) -> None:
    """Every corner of the bounds box is admissible (``jamctl.model.admissible``) for every shape
    of the data: each Eq. (5) factor is monotone in each constant, so then the whole box is."""
    import itertools

    from jamctl.model import admissible

    rgs = sorted({float(prob.q0[0])} | {float(x.rg) for x in (*prob.series, *prob.targets,
                                                              *prob.runs)})  # fmt: skip

    def bad(theta):
        return next((w for rg in rgs if (w := admissible.violation(rg, prob.q(theta)[3:]))), None)

    for corner in itertools.product(*zip(prob.lower, prob.upper)):
        why = bad(np.array(corner))
        if why:
            at = ", ".join(f"{n} = {x:g}" for n, x in zip(prob.free, corner))
            raise InputError(
                f"{where}: calibrate.free: the bounds reach an inadmissible model at {at}: "
                f"{why}; narrow the bounds{_narrower(prob, np.array(corner), bad)}"
            )


def _narrower(prob: Problem, corner: np.ndarray, bad) -> str:
    """A hint: the first free parameter whose bound, moved towards its start (the others at
    ``corner``), makes the corner admissible, found by bisection."""
    if bad(prob.start):
        return ""
    for i, name in enumerate(prob.free):
        lo, hi = float(prob.start[i]), float(corner[i])  # admissible .. not
        trial = corner.copy()
        trial[i] = lo
        if bad(trial):
            continue
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            trial[i] = mid
            lo, hi = (lo, mid) if bad(trial) else (mid, hi)
        side = "upper" if corner[i] >= prob.start[i] else "lower"
        return f" (e.g. the {side} bound of {name} to {lo:.6g})"
    return ""


def _data_set(scene, k: int, d: dict) -> tuple[list[Series], list[Target]]:
    where, key = str(scene.path), f"data[{k}]"
    kind = v.choice(f"{key}.kind", d.get("kind"), DATA_KINDS, where)
    rg_default = d.get("rg")
    if rg_default is not None and (kind == "targets" or np.isscalar(rg_default)):
        rg_default = v.number(f"{key}.rg", rg_default, v.OPEN_UNIT, where)
    elif rg_default is not None:  # a column of shapes, inline (checked with the columns)
        rg_default = None
    if kind == "targets":
        return [], _targets(where, key, d, rg_default)
    ycol = CURVES[kind]
    names = {"gamma", ycol, "rg", "sigma", *(STEADY if kind == "orientation_curve" else ())}
    extra = sorted(set(d) - {"kind", "file", "label"} - names)
    if extra:
        raise InputError(f"{where}: {key}.{extra[0]}: unknown; allowed: file (or the columns "
                         f"inline: {', '.join(sorted(names))}), rg, sigma, label")  # fmt: skip
    given = _header(_data_path(scene, key, d)) if "file" in d else set(d)
    steady = kind == "orientation_curve" and (
        given >= {"rg", *STEADY} if "file" in d else given >= set(STEADY)
    )
    if kind == "orientation_curve" and given & set(STEADY) and given & {"gamma", ycol}:
        raise InputError(
            f"{where}: {key}: mixes the curve's columns (gamma, {ycol}) with the steady state's "
            f"({', '.join(sorted(given & set(STEADY)))}); allowed: one of the two forms"
        )
    if steady:
        return [], _steady_targets(scene, key, d)
    path, cols = _columns(scene, key, d, ("gamma", ycol), ("rg", "sigma"))
    if np.any(cols[ycol] <= 0):
        raise InputError(f"{path}: {ycol}: allowed: ratios > 0 (tau_cr and A_p are positive)")
    sig_set = None if "sigma" in cols else d.get("sigma")  # a column, or the set's one sigma
    if sig_set is not None:
        sig_set = v.number(f"{key}.sigma", sig_set, v.POSITIVE, where)
    n = len(cols["gamma"])
    rg = cols.get("rg")
    if rg is None:
        if rg_default is None:
            raise InputError(f"{path}: rg: no rg column and no {key}.rg; allowed: either")
        rg = np.full(n, rg_default)
    sigma = cols.get("sigma")
    weighted = sigma is not None or sig_set is not None
    if sigma is None:
        sigma = np.full(n, 1.0 if sig_set is None else sig_set)
    if np.any(sigma <= 0):
        raise InputError(f"{path}: sigma: allowed: positive numbers")
    if np.any(np.abs(rg) >= 1):
        raise InputError(f"{path}: rg: allowed: numbers in (-1, 1)")
    if np.any(cols["gamma"] < 0):
        raise InputError(f"{path}: gamma: allowed: strains >= 0 after the reversal")
    out = []
    label = str(d.get("label", key))
    for r in dict.fromkeys(rg.tolist()):
        m = rg == r
        g = cols["gamma"][m]
        if np.any(np.diff(g) <= 0):
            raise InputError(
                f"{path}: gamma: not increasing for rg = {r:g}; allowed: strictly increasing "
                "strains per shape"
            )
        if g[-1] <= 0:
            raise InputError(f"{path}: gamma: every point of rg = {r:g} is at gamma = 0; "
                             "allowed: at least one strain > 0 after the reversal")  # fmt: skip
        out.append(Series(f"{label}:rg={r:g}", float(r), ycol, g, cols[ycol][m], sigma[m],
                          weighted))  # fmt: skip
    return out, []


def _data_path(scene, key: str, d: dict) -> Path:
    return (Path(scene.path).parent / str(d["file"])).resolve()


def _columns(scene, key: str, d: dict, required: tuple, optional: tuple):
    """``(where, {column: values})`` of a data set: its CSV ``file`` or its inline columns."""
    if "file" in d:
        if any(c in d for c in (*required, *optional) if c not in ("rg", "sigma")):
            raise InputError(f"{scene.path}: {key}: both a file and inline columns; allowed: one")
        path = _data_path(scene, key, d)
        return path, _read_csv(path, required, optional)
    where = f"{scene.path}: {key}"
    missing = [c for c in required if c not in d]
    if missing:
        raise InputError(f"{where}.file: required, or the columns inline ({', '.join(required)})")
    cols = {}
    for c in (*required, *optional):
        if c not in d or (c in ("rg", "sigma") and np.isscalar(d[c])):
            continue  # a scalar rg / sigma is the set's value, not a column
        vals = d[c]
        if isinstance(vals, (str, bytes)) or not hasattr(vals, "__len__"):
            raise InputError(f"{where}.{c}: allowed: a list of numbers")
        cols[c] = np.array([v.number(f"{key}.{c}[{i}]", x.item() if isinstance(x, np.generic)
                                     else x, v.ANY, str(scene.path))
                            for i, x in enumerate(vals)], float)  # fmt: skip
    n = {len(x) for x in cols.values()}
    if len(n) != 1 or 0 in n:
        raise InputError(f"{where}: columns: allowed: non-empty lists of one length")
    if n.pop() > MAX_POINTS:
        raise InputError(f"{where}: columns: allowed: at most {MAX_POINTS} points")
    return where, cols


def _header(path: Path) -> set:
    return set(_read_rows(path)[0])


def _steady_targets(scene, key: str, d: dict) -> list[Target]:
    """Steady-state orientation rows ``rg, A_xx, A_yy, A_xy`` as targets (one per component)."""
    path, cols = _columns(scene, key, d, ("rg", *STEADY), ("sigma",))
    n = len(cols["rg"])
    sigma = cols.get("sigma")
    if sigma is None:
        if "sigma" not in d:
            raise InputError(f"{path}: sigma: no sigma column and no {key}.sigma; allowed: either "
                             "(a steady state needs its tolerance)")  # fmt: skip
        sigma = np.full(n, v.number(f"{key}.sigma", d["sigma"], v.POSITIVE, str(scene.path)))
    if np.any(np.abs(cols["rg"]) >= 1) or np.any(sigma <= 0):
        raise InputError(f"{path}: rg: allowed: numbers in (-1, 1), with sigma > 0")
    for c, (lo, hi) in {"A_xx": (0, 1), "A_yy": (0, 1), "A_xy": (-0.5, 0.5)}.items():
        if np.any(cols[c] < lo) or np.any(cols[c] > hi):
            raise InputError(f"{path}: {c}: allowed: values in [{lo:g}, {hi:g}] (an orientation "
                             "tensor has trace 1 and is positive semi-definite)")  # fmt: skip
    return [Target(f"{key}:{c}@rg={r:g}", float(r), c, float(cols[c][i]), float(sigma[i]))
            for i, r in enumerate(cols["rg"]) for c in STEADY]  # fmt: skip


def _argmax(where: str, key: str, val) -> Check:
    bad = InputError(f"{where}: {key}.argmax_rg: allowed: [value, [shapes in (-1, 1)]]")
    if not (isinstance(val, list) and len(val) == 2 and isinstance(val[1], list) and val[1]):
        raise bad
    y = v.number(f"{key}.argmax_rg[0]", val[0], v.OPEN_UNIT, where)
    over = tuple(v.number(f"{key}.argmax_rg[1]", r, v.OPEN_UNIT, where) for r in val[1])
    if y not in over:
        raise bad
    return Check(f"{key}:argmax_rg", "argmax_rg", y, over)


def _time_series(scene, k: int, d: dict) -> TimeSeries:
    where, key = str(scene.path), f"data[{k}]"
    extra = sorted(set(d) - {"kind", "file", "rg", "sigma", "label", "level", "t_hat",
                             "shear_rate", "gamma"})  # fmt: skip
    if extra:
        raise InputError(f"{where}: {key}.{extra[0]}: unknown; allowed: file (or the columns "
                         "inline: t_hat, shear_rate or gamma), rg, level, sigma, "
                         "label")  # fmt: skip
    for req in ("level", "rg"):
        if req not in d:
            raise InputError(f"{where}: {key}.{req}: required for a time series")
    rg = v.number(f"{key}.rg", d["rg"], v.OPEN_UNIT, where)
    level = v.number(f"{key}.level", d["level"], v.Range(1, None, True), where)
    path, cols = _columns(scene, key, d, ("t_hat",), ("shear_rate", "gamma", "sigma"))
    what = [c for c in ("shear_rate", "gamma") if c in cols]
    if len(what) != 1:
        raise InputError(f"{path}: shear_rate: allowed: one of the columns shear_rate, gamma")
    t = cols["t_hat"]
    if np.any(t <= 0) or np.any(np.diff(t) <= 0):
        raise InputError(f"{path}: t_hat: allowed: strictly increasing times > 0")
    if np.any(cols[what[0]] < 0):
        raise InputError(f"{path}: {what[0]}: allowed: values >= 0 (in the traction's direction)")
    sigma = cols.get("sigma")
    weighted = sigma is not None or "sigma" in d
    if sigma is None:
        s0 = 1.0 if "sigma" not in d else v.number(f"{key}.sigma", d["sigma"], v.POSITIVE, where)
        sigma = np.full(len(t), s0)
    if np.any(sigma <= 0):
        raise InputError(f"{path}: sigma: allowed: positive numbers")
    label = str(d.get("label", key))
    return TimeSeries(label, rg, level, what[0], t, cols[what[0]], sigma, weighted)


def _targets(where: str, key: str, d: dict, rg) -> list[Target]:
    if rg is None:
        raise InputError(f"{where}: {key}.rg: required for targets (the shape they describe)")
    out = []
    for name, val in d.items():
        if name in ("kind", "rg", "label"):
            continue
        what, level = name, None
        if name == "gamma_cr" and isinstance(val, dict):  # TOML read gamma_cr.1.1 as tables
            raise InputError(f'{where}: {key}.gamma_cr: a dotted key, which TOML reads as nested '
                             'tables; allowed: the key quoted, e.g. "gamma_cr.1.1" = [0.62, '
                             "0.005]")  # fmt: skip
        if name.startswith("gamma_cr."):
            what = "gamma_cr"
            # a level <= 1 is reached at the reversal itself, whatever the parameters
            level = v.number(f"{key}.{name} (level)", _level(where, key, name),
                             v.Range(1, None, True), where)  # fmt: skip
        elif name not in ("tau_cr_max_ratio", "tau_cr_min_ratio"):
            raise InputError(
                f"{where}: {key}.{name}: unknown target; allowed: tau_cr_max_ratio, "
                "tau_cr_min_ratio, gamma_cr.LEVEL"
            )
        if not (isinstance(val, list) and len(val) == 2):
            raise InputError(f"{where}: {key}.{name}: allowed: [value, tolerance]")
        y = v.number(f"{key}.{name}[0]", val[0], v.Range(), where)
        s = v.number(f"{key}.{name}[1]", val[1], v.POSITIVE, where)
        out.append(Target(f"{key}:{name}@rg={rg:g}", rg, what, y, s, level))
    if not out:
        raise InputError(f"{where}: {key}: no targets; allowed: tau_cr_max_ratio, ...")
    return out


def _level(where, key, name) -> float:
    try:
        return float(name.split(".", 1)[1])
    except ValueError:
        raise InputError(
            f"{where}: {key}.{name}: allowed: gamma_cr.LEVEL, e.g. gamma_cr.1.1"
        ) from None


def _read_rows(path: Path) -> list[list[str]]:
    """The rows of a data CSV (header first), read strictly: a regular UTF-8 file (a BOM is
    allowed), no blank rows (trailing ones are dropped), fields of at most 128 kB, unique column
    names."""
    import stat

    try:
        st = path.stat()
    except OSError:
        raise InputError(f"{path}: file: no such data file") from None
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{path}: file: not a regular file; allowed: a CSV file")
    note_input(path)
    try:
        with path.open(newline="", encoding="utf-8-sig") as f:
            rows = list(csv.reader(f))
    except UnicodeDecodeError:
        raise InputError(f"{path}: file: not UTF-8 text; allowed: a UTF-8 CSV file") from None
    except csv.Error as e:
        raise InputError(f"{path}: file: not a CSV file ({e})") from None
    while rows and not any(x.strip() for x in rows[-1]):
        rows.pop()
    if not rows:
        raise InputError(f"{path}: file: empty; allowed: a header row and data rows")
    head = [h.strip() for h in rows[0]]
    dup = next((h for h in head if head.count(h) > 1), None)
    if dup is not None:
        raise InputError(f"{path}: {dup}: the column appears twice; allowed: unique columns")
    return [head, *rows[1:]]


def _read_csv(path: Path, required: tuple, optional: tuple) -> dict[str, np.ndarray]:
    """Numeric columns of a CSV file (header row), checked: required present, all finite."""
    rows = _read_rows(path)
    head = rows[0]
    missing = [c for c in required if c not in head]
    if missing:
        raise InputError(f"{path}: {missing[0]}: missing column; required: {', '.join(required)}")
    if len(rows) - 1 > MAX_POINTS:
        raise InputError(f"{path}: file: {len(rows) - 1} rows; allowed: at most {MAX_POINTS}")
    # a column the data set does not read is refused, not ignored: a misspelt "sigma" would
    # otherwise weigh every point 1 without a word (an empty name: a trailing comma)
    extra = [c for c in head if c and c not in (*required, *optional)]
    if extra:
        raise InputError(f"{path}: {extra[0]}: unknown column; allowed: "
                         f"{', '.join((*required, *optional))}")  # fmt: skip
    blank = next((i for i, row in enumerate(rows[1:], start=2)
                  if not any(x.strip() for x in row)), None)  # fmt: skip
    if blank is not None:
        raise InputError(f"{path}: row {blank}: blank; allowed: data rows without blank rows "
                         "between them")  # fmt: skip
    long = next((i for i, row in enumerate(rows[1:], start=2)
                 if any(x.strip() for x in row[len(head):])), None)  # fmt: skip
    if long is not None:  # a value under no column (a shifted row): refused, not dropped
        raise InputError(f"{path}: row {long}: {len(rows[long - 1])} values under "
                         f"{len(head)} columns; allowed: one value per column")  # fmt: skip
    out = {}
    for c in (*required, *optional):
        if c not in head:
            continue
        j = head.index(c)
        vals = []
        for i, row in enumerate(rows[1:], start=2):
            try:
                x = float(row[j])
            except (ValueError, IndexError):
                raise InputError(f"{path}: {c}: row {i}: not a number") from None
            if not math.isfinite(x):
                raise InputError(f"{path}: {c}: row {i}: {row[j]}; allowed: a finite number")
            vals.append(x)
        out[c] = np.array(vals)
    if len(out[required[0]]) == 0:
        raise InputError(f"{path}: file: no data rows")
    return out
