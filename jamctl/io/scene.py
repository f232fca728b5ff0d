"""Scene files (TOML): one scenario each, validated with one-line errors.

Every error names the file, the key and what is allowed (``SceneError``); the CLI prints it and
exits with status 2. Every key and its meaning: the documentation's Scene files page (generated from
:mod:`jamctl.io.settings`).
"""

from __future__ import annotations

import copy
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from jamctl.errors import SceneError
from jamctl.io import validate
from jamctl.io.output import file_label, note_input
from jamctl.io.schedule import Schedule
from jamctl.io.settings import InitialState, Parameters, SolverSettings, check_direct

#: Defaults of the tables, from the typed settings (sources: docs, The model).
DEFAULT_PARAMETERS: dict[str, Any] = Parameters.defaults()
DEFAULT_SOLVER: dict[str, Any] = SolverSettings.defaults()
#: Accuracy presets: tolerances and grids set together (measured error and cost: docs, Speed and
#: accuracy).
#: Keys given explicitly in the scene or by --set win over the preset.
PRESETS: dict[str, dict[str, Any]] = {
    # reltol 1e-7: the stress criterion's tolerance (1e-6) must be >= 10 reltol
    "fast": {"reltol": 1e-7, "abstol": 1e-9, "output_dt": 10.0, "strain_tol": 1e-8, "cells": 32},
    "default": {
        "reltol": 1e-8,
        "abstol": 1e-10,
        "output_dt": 2.0,
        "strain_tol": 1e-12,
        "cells": 64,
    },
    "precise": {
        "reltol": 1e-11,
        "abstol": 1e-13,
        "output_dt": 1.0,
        "strain_tol": 1e-13,
        "cells": 256,
    },
}
DEFAULT_INITIAL: dict[str, Any] = InitialState.defaults()
DEFAULT_LOADING: dict[str, Any] = {"levels": None, "reversal_times": [0.0], "t_end": None}

TABLES = {
    "parameters": DEFAULT_PARAMETERS,
    "solver": DEFAULT_SOLVER,
    "initial": DEFAULT_INITIAL,
    "loading": DEFAULT_LOADING,
}
#: The tables of one kind of scene each (validated by that kind's job).
KIND_TABLES = {
    "critical": ("critical",),
    "protocol": ("protocol",),
    "calibrate": ("calibrate",),
    "control": ("control", "plant", "estimator"),
}
TOP_KEYS = {"description", "kind", "cases", "data", *TABLES, *sum(KIND_TABLES.values(), ())}
KINDS = ("simulate", "critical", "protocol", "calibrate", "control")
#: Parameters of the layer only (cells, orientational diffusion), and the kinds whose model is
#: the homogeneous cell: there these keys have no effect and are refused. (A control scene's
#: [parameters] are also its plant's, which may be layered.)
LAYER_KEYS = ("cells", "alpha")
HOMOGENEOUS_KINDS = ("critical", "protocol", "calibrate")
#: Tables ``--set table.key=value`` may set.
SET_TABLES = {*TABLES, *sum(KIND_TABLES.values(), ())}
MAX_SCENE_BYTES = 2**20  #: a scene file is settings, not data
#: The bundled scenes (``problems/`` of the source tree, shipped in the wheel).
BUNDLED = Path(__file__).resolve().parents[1] / "scenes"


def bundled_scenes() -> dict[str, tuple[Path, str]]:
    """``{name: (path, description)}`` of the bundled scenes, sorted by name."""
    out = {}
    for path in sorted(BUNDLED.glob("*.toml")):
        try:
            desc = tomllib.loads(path.read_text(encoding="utf-8-sig")).get("description", "")
        except (OSError, tomllib.TOMLDecodeError):  # pragma: no cover - shipped files parse
            desc = ""
        out[path.stem] = (path, " ".join(str(desc).split()))
    return out


def resolve(scene: str | Path) -> Path:
    """A scene file: ``scene`` itself if it is a file (a path always wins over a name), else the
    bundled scene of that name (``fig4_double_reversal`` or ``fig4_double_reversal.toml``;
    also where a folder of that name, e.g. an earlier ``--out``, sits in the current one)."""
    if not isinstance(scene, (str, os.PathLike)) or not str(scene).strip():
        raise SceneError(f"scene: {scene!r} is not allowed; allowed: a Scene, the path of a "
                         "scene file or the name of a bundled scene")  # fmt: skip
    path = Path(scene)
    if (path.exists() and not path.is_dir()) or len(path.parts) != 1:
        return path
    named = BUNDLED / (path.name if path.suffix == ".toml" else f"{path.name}.toml")
    return named if named.is_file() else path


@dataclass
class Case:
    label: str
    schedule: Schedule


@dataclass
class Scene:
    path: Path
    name: str
    description: str
    kind: str
    parameters: Parameters
    solver: SolverSettings
    initial: InitialState
    cases: list
    critical: dict
    protocol: dict
    calibrate: dict = field(default_factory=dict)  # kind = "calibrate": [calibrate] table
    data: list = field(default_factory=list)  # kind = "calibrate": the [[data]] sets
    control: dict = field(default_factory=dict)  # kind = "control": [control]
    plant: dict = field(default_factory=dict)  # kind = "control": [plant] (and [plant.spread])
    estimator: dict = field(default_factory=dict)  # kind = "control": [estimator]


def _err(path, key, msg):
    return SceneError(f"{path}: {key}: {msg}")


def _number(path, key, v, lo=None, hi=None, lo_open=False, hi_open=False, integer=False):
    """A finite number in the range (see :mod:`jamctl.io.validate`)."""
    return validate.number(key, v, validate.Range(lo, hi, lo_open, hi_open, integer), str(path))


def _choice(path, key, v, allowed):
    return validate.choice(key, v, allowed, str(path))


def _schedule(path, key, pre, points) -> Schedule:
    pre = _number(path, f"{key}.pre", pre)
    if (
        not isinstance(points, list)
        or not points
        or not all(isinstance(p, list) and len(p) == 2 for p in points)
    ):
        raise _err(path, f"{key}.schedule", "must be a non-empty list of [t_hat, level] pairs")
    pts = []
    for k, (t, v) in enumerate(points):
        t = _number(path, f"{key}.schedule[{k}].t_hat", t, 0, None)
        v = _number(path, f"{key}.schedule[{k}].level", v)
        pts.append((float(t), float(v)))
    if not pts[-1][0] > 0 and all(t == 0 for t, _ in pts):
        raise _err(path, f"{key}.schedule", "ends at t_hat = 0; allowed: [t_hat, level] pairs "
                   "up to a t_hat > 0 (at least two points)")  # fmt: skip
    try:
        return Schedule(pre=float(pre), points=tuple(pts))
    except ValueError as e:
        raise _err(path, f"{key}.schedule", f"{e}") from None


def merge_table(path, name, given, defaults):
    if not isinstance(given, dict):
        raise _err(path, name, "must be a table")
    unknown = sorted(set(given) - set(defaults))
    if unknown:
        raise _err(
            path, f"{name}.{unknown[0]}", f"unknown key; allowed: {', '.join(sorted(defaults))}"
        )
    out = copy.deepcopy(defaults)
    out.update(given)
    return out


def load_scene(path: str | Path, overrides: list[tuple[str, Any]] | None = (),
               label: str = "--set") -> Scene:  # fmt: skip
    """Read, merge defaults, apply ``--set`` overrides and validate a scene file (a path, or the
    name of a bundled scene: :func:`resolve`). ``label``: how messages name an override
    (``--set``; the API's ``keyword``)."""
    path = resolve(path)
    if path.is_dir():
        raise SceneError(f"{path}: file: is a directory; allowed: a scene file (TOML)")
    if path.exists() and not path.is_file():  # a FIFO, a device, a socket
        raise SceneError(f"{path}: file: not a regular file; allowed: a scene file (TOML)")
    if not path.is_file():
        names = ", ".join(bundled_scenes())
        raise SceneError(f"{path}: file: no such scene file; allowed: a scene file or a "
                         f"bundled scene ({names}; jamctl scenes lists them)")  # fmt: skip
    if path.stat().st_size > MAX_SCENE_BYTES:
        raise SceneError(
            f"{path}: file: {path.stat().st_size} bytes; allowed: a scene file of "
            f"at most {MAX_SCENE_BYTES // 2**20} MiB (data belongs in CSV files)"
        )
    note_input(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8-sig"))
    except UnicodeDecodeError as e:
        raise SceneError(
            f"{path}: file: not UTF-8 text (byte {e.start}); allowed: a UTF-8 TOML file"
        ) from None
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"{path}: file: not valid TOML ({' '.join(str(e).split())})") from None
    except RecursionError:
        raise SceneError(
            f"{path}: file: nested too deeply; allowed: the tables of a scene (docs: Scene files)"
        ) from None
    unknown = sorted(set(raw) - TOP_KEYS)
    if unknown:
        raise _err(path, unknown[0], f"unknown key; allowed: {', '.join(sorted(TOP_KEYS))}")
    if not isinstance(raw.get("description"), str) or not raw["description"].strip():
        raise _err(path, "description", "a one-line description string is required")
    kind = _choice(path, "kind", raw.get("kind", "simulate"), KINDS)
    plain = []
    for key, value in overrides or ():  # "table.key" overrides go into the file's own tables
        table, dot, sub = key.partition(".")
        if not dot:
            plain.append((key, value))
        elif table in SET_TABLES and sub and all(sub.split(".")):
            owner = next((k for k, ts in KIND_TABLES.items() if table in ts), None)
            if owner is not None and owner != kind:
                raise SceneError(
                    f'{path}: {label} {key}: applies to kind = "{owner}" scenes only; this scene '
                    f'is kind = "{kind}" (an option the scene ignores is refused)'
                )
            *inner, last = [table, *sub.split(".")]  # a nested table too: plant.spread.rg
            tab = raw
            for k, name in enumerate(inner):
                tab = tab.setdefault(name, {})
                if not isinstance(tab, dict):
                    raise _err(path, ".".join(inner[: k + 1]), "must be a table")
            tab[last] = value
        else:
            raise SceneError(
                f"{path}: {label} {key}: unknown table; allowed: {', '.join(sorted(SET_TABLES))}"
            )
    tables = {name: merge_table(path, name, raw.get(name, {}), d) for name, d in TABLES.items()}
    given = {k for n in ("parameters", "solver") for k in raw.get(n, {})}
    for key, value in plain:
        owners = [n for n, d in TABLES.items() if key in d and n != "loading"]
        if not owners:
            allowed = sorted(k for n, d in TABLES.items() if n != "loading" for k in d)
            raise SceneError(f"{path}: {label} {key}: unknown key; allowed: {', '.join(allowed)}")
        tables[owners[0]][key] = value
        given.add(key)
    inert = [k for k in LAYER_KEYS if k in given]
    if kind in HOMOGENEOUS_KINDS and inert:
        raise SceneError(f'{path}: parameters.{inert[0]}: has no effect on a kind = "{kind}" '
                         "scene (its model is the homogeneous cell, no layer); allowed: omit "
                         "it")  # fmt: skip
    acc = _choice(path, "solver.accuracy", tables["solver"]["accuracy"], tuple(PRESETS))
    for key, value in PRESETS[acc].items():
        if key not in given:
            tables["parameters" if key == "cells" else "solver"][key] = value
    where = str(path)
    parameters = Parameters.from_table(tables["parameters"], where)
    check_direct({k: tables["parameters"][k] for k in given if k in tables["parameters"]}, where)
    solver = SolverSettings.from_table(tables["solver"], where)
    initial = InitialState.from_table(tables["initial"], where)
    if initial.band_rg is not None:
        from jamctl.model import admissible

        admissible.check_shapes([initial.band_rg], parameters.shape_vector(),
                                f"{where}: initial.band_rg")  # fmt: skip
    cases = _cases(path, raw, tables["loading"]) if kind == "simulate" else []
    crit = raw.get("critical", {})
    prot = raw.get("protocol", {})
    cal = raw.get("calibrate", {})
    data = raw.get("data", [])
    ctl = {name: raw.get(name, {}) for name in KIND_TABLES["control"]}
    for name, tab in (("critical", crit), ("protocol", prot), ("calibrate", cal), *ctl.items()):
        if not isinstance(tab, dict):
            raise _err(path, name, "must be a table")
    if not isinstance(data, list) or not all(isinstance(d, dict) for d in data):
        raise _err(path, "data", "must be an array of tables ([[data]])")
    if (cal or data) and kind != "calibrate":
        raise _err(path, "calibrate" if cal else "data", 'applies to kind = "calibrate" only')
    for name, tab in (("critical", crit), ("protocol", prot), *ctl.items()):
        owner = next(k for k, ts in KIND_TABLES.items() if name in ts)
        if tab and kind != owner:
            raise _err(path, name, f'applies to kind = "{owner}" only (this scene: "{kind}")')
    return Scene(
        path=path,
        name=path.stem,
        description=raw["description"].strip(),
        kind=kind,
        parameters=parameters,
        solver=solver,
        initial=initial,
        cases=cases,
        critical=crit,
        protocol=prot,
        calibrate=cal,
        data=data,
        **ctl,
    )


def _cases(path, raw, loading) -> list[Case]:
    cases = []
    if loading["levels"] is not None:
        lv, times, t_end = loading["levels"], loading["reversal_times"], loading["t_end"]
        if not isinstance(lv, list) or not lv:
            raise _err(path, "loading.levels", "must be a non-empty list of |tau_b|/tau_cr^s")
        for k, v in enumerate(lv):  # the pre-shear is at -level: a steady flow needs > 1
            _number(path, f"loading.levels[{k}]", v, 0, None, True)
            if not v > 1:
                raise _err(path, f"loading.levels[{k}]", f"{v:g}; allowed: > 1 (the steady "
                           "shear before the first reversal is at the same level, and flows "
                           "only above tau_cr^s)")  # fmt: skip
        validate.distinct_levels("loading.levels", lv, str(path))
        if not isinstance(times, list) or not times:
            raise _err(path, "loading.reversal_times", "must be a non-empty list of t_hat")
        for k, t in enumerate(times):
            _number(path, f"loading.reversal_times[{k}]", t, 0, None)
        if any(b <= a for a, b in zip(times, times[1:])):
            raise _err(path, "loading.reversal_times", "must be strictly increasing")
        if t_end is None:
            raise _err(path, "loading.t_end", "is required with loading.levels")
        _number(path, "loading.t_end", t_end)
        if not t_end > times[-1]:
            raise _err(path, "loading.t_end", f"{t_end:g}; allowed: after the last of "
                       f"loading.reversal_times ({times[-1]:g})")  # fmt: skip
        for v in lv:
            cases.append(
                Case(
                    label=validate.level_key(v),
                    schedule=Schedule.reversals(float(v), [float(t) for t in times], float(t_end)),
                )
            )
    given = raw.get("cases", [])
    if not isinstance(given, list):  # [cases] (one table) where [[cases]] (an array) is meant
        raise _err(path, "cases", "must be an array of tables, one [[cases]] per case")
    for k, c in enumerate(given):
        key = f"cases[{k}]"
        if not isinstance(c, dict):
            raise _err(path, key, "must be a table")
        extra = sorted(set(c) - {"label", "pre", "schedule"})
        if extra:
            raise _err(path, f"{key}.{extra[0]}", "unknown key; allowed: label, pre, schedule")
        for need in ("pre", "schedule"):
            if need not in c:
                raise _err(path, f"{key}.{need}", "is required")
        sch = _schedule(path, key, c["pre"], c["schedule"])
        if not abs(sch.pre) > 1:
            raise _err(path, f"{key}.pre", f"{sch.pre:g}; allowed: |pre| > 1 (the steady shear "
                       "before the schedule flows only above tau_cr^s)")  # fmt: skip
        cases.append(Case(label=str(c.get("label", f"case {k}")), schedule=sch))
    if not cases:
        raise _err(path, "loading", "a simulate scene needs loading.levels or [[cases]]")
    seen: dict[str, str] = {}  # a label names the case's files (fields_<label>.nc) and columns
    for c in cases:
        safe = file_label(c.label)
        if not c.label.strip():
            raise _err(path, "cases.label", "'' is not allowed; allowed: a non-empty label")
        if safe in seen:
            what = "is given twice" if seen[safe] == c.label else (
                f"names the same files as {seen[safe]!r}")  # fmt: skip
            raise _err(path, "cases.label", f"{c.label!r} {what}; allowed: distinct labels "
                       "(after letters, digits and -_. , other characters read as _)")  # fmt: skip
        seen[safe] = c.label
    return cases
