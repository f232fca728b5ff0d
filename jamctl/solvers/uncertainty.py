"""Uncertainty of the jamming boundary tau_cr^max(r_g) (``jamctl phase-diagram
--uncertainty FILE``): parameter means and covariance in, a band out, two ways side by side:

* linearised: ``sd(r_g) = sqrt(g Sigma g^T)`` with g the exact gradient of tau_cr^max/tau_cr^s in
  the parameters (:mod:`jamctl.solvers.sensitivity`, envelope theorem);
* sampled: N draws from the normal distribution, each boundary by the batch solver, through the
  sweep executor (serial / processes / Dask), with the sample's sd and 2.5 / 97.5 % quantiles.

Input: the ``calibration.json`` of a fit (values, standard errors and correlations of its free
parameters; an unidentifiable fit is refused: it has no covariance), or a TOML file with a table
``[uncertainty]`` of ``name = [mean, sd]`` (independent). Parameters: ``mu_s`` and the Eq. (5)
constants.
"""

from __future__ import annotations

import json
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jamctl.errors import InputError, SolverError
from jamctl.io import validate as v
from jamctl.io.output import note_input
from jamctl.model import equations as model
from jamctl.solvers.sensitivity import PARAMETERS

NAMES = ("mu_s", "lambda_k", "psi_c", "psi_k", "eta_c", "eta_k")


@dataclass(frozen=True)
class Uncertainty:
    names: tuple[str, ...]
    mean: np.ndarray
    cov: np.ndarray
    source: str
    #: a calibration's model (its provenance ``model`` block: the fixed constants, the pressure
    #: reading), which the boundary must then be drawn with too; None for a TOML spread
    model: dict | None = None


def load(path: str | Path | Mapping, caller: str = "phase_diagram") -> Uncertainty:
    """Means and covariance from a ``calibration.json`` or an ``[uncertainty]`` TOML file, or
    from Python a mapping as that table (``{"psi_c": [0.85, 0.02]}``; errors then name the
    ``caller``) or the ``CalibrationResult`` of a fit."""
    if getattr(path, "kind", None) == "calibrate" and isinstance(getattr(path, "data", 0), dict):
        where = f"{caller}: uncertainty (a CalibrationResult)"
        names, mean, cov, model = _from_calibration(where, json.dumps(path.data))
        return Uncertainty(names, mean, cov, "uncertainty (a CalibrationResult)", model)
    if isinstance(path, Mapping):
        names, mean, cov = _from_table(caller, dict(path))
        return Uncertainty(names, mean, cov, "uncertainty (a mapping)", None)
    if not isinstance(path, (str, os.PathLike)) or not str(path).strip():
        raise InputError(
            f"{caller}: uncertainty: {_short(path)} is not allowed; "
            "allowed: the path of a calibration.json or an [uncertainty] TOML file, a mapping "
            "{name: [mean, sd]} or a CalibrationResult"
        )
    path = Path(path)
    if not path.is_file():
        what = "not a regular file" if path.exists() else "no such uncertainty file"
        raise InputError(f"{path}: file: {what}; allowed: a calibration.json or TOML file")
    if path.stat().st_size > 2**20:
        raise InputError(f"{path}: file: larger than 1 MiB; allowed: a calibration.json or TOML")
    note_input(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError):
        raise InputError(
            f"{path}: file: not UTF-8 text; allowed: a calibration.json or TOML"
        ) from None
    model = None
    if path.suffix == ".json":
        names, mean, cov, model = _from_calibration(path, text)
    else:
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise InputError(f"{path}: file: not valid TOML ({' '.join(str(e).split())})") from None
        extra = sorted(set(doc) - {"uncertainty"})
        if extra:
            raise InputError(f"{path}: {extra[0]}: unknown key; allowed: uncertainty")
        names, mean, cov = _from_table(str(path), doc.get("uncertainty"))
    return Uncertainty(names, mean, cov, str(path), model)


def _short(value, width: int = 40) -> str:
    """``repr(value)``, cut to ``width`` characters for an error message."""
    r = repr(value)
    return r if len(r) <= width else r[: width - 3] + "..."


def _from_table(where: str, tab) -> tuple[tuple, np.ndarray, np.ndarray]:
    """Names, means and (diagonal) covariance of an ``[uncertainty]`` table of ``name = [mean,
    sd]``, each checked (``where``: the file, or the API call for a mapping)."""
    if not isinstance(tab, dict) or not tab:
        raise InputError(f"{where}: uncertainty: required, name = [mean, sd]")
    names = tuple(tab)
    mean, sd = [], []
    for n in names:
        if n not in NAMES:
            raise InputError(f"{where}: uncertainty.{n}: allowed parameters: {', '.join(NAMES)}")
        val = tab[n]
        if not (isinstance(val, (list, tuple)) and len(val) == 2):
            raise InputError(f"{where}: uncertainty.{n}: allowed: [mean, sd]")
        mean.append(v.number(f"uncertainty.{n}[0]", val[0], v.POSITIVE, where))
        sd.append(v.number(f"uncertainty.{n}[1]", val[1], v.POSITIVE, where))
    return names, np.array(mean), np.diag(np.square(sd))


def _from_calibration(path: Path | str, text: str
                      ) -> tuple[tuple, np.ndarray, np.ndarray, dict | None]:  # fmt: skip
    """Names, means, covariance and model of a ``calibration.json``, each field checked: finite
    values, finite stderr >= 0, a symmetric positive semi-definite correlation with unit
    diagonal; the model is its provenance block's (None in files written before it existed)."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError:
        raise InputError(f"{path}: file: not valid JSON; allowed: a calibration.json") from None
    d = doc.get("parameters") if isinstance(doc, dict) else None
    if not isinstance(d, dict) or not d or not all(isinstance(x, dict) for x in d.values()):
        raise InputError(f"{path}: parameters: missing; allowed: a calibration.json")
    names = tuple(d)
    for n in names:
        if n not in NAMES:
            raise InputError(f"{path}: parameters.{n}: allowed parameters: {', '.join(NAMES)}")
        for key in ("value", "stderr"):
            if key not in d[n]:
                raise InputError(f"{path}: parameters.{n}.{key}: missing")
    if any(d[n]["stderr"] is None for n in names) or doc.get("correlation") is None:
        raise InputError(f"{path}: stderr: the fit has no covariance (unidentifiable or no "
                         "dof); allowed: a fit with intervals")  # fmt: skip
    mean = np.array([v.number(f"parameters.{n}.value", d[n]["value"], v.ANY, str(path))
                     for n in names], float)  # fmt: skip
    sd = np.array([v.number(f"parameters.{n}.stderr", d[n]["stderr"], v.NON_NEGATIVE, str(path))
                   for n in names], float)  # fmt: skip
    corr = doc["correlation"]
    shape_ok = (
        isinstance(corr, list)
        and len(corr) == len(names)
        and all(isinstance(r, list) and len(r) == len(names) for r in corr)
    )
    if not shape_ok:
        raise InputError(f"{path}: correlation: allowed: a {len(names)}x{len(names)} matrix")
    for i, row in enumerate(corr):
        for j, x in enumerate(row):
            v.number(f"correlation[{i}][{j}]", x, v.Range(-1 - 1e-9, 1 + 1e-9), str(path))
    C = np.array(corr, float)
    if np.abs(C - C.T).max() > 1e-9 or np.abs(np.diag(C) - 1).max() > 1e-9:
        raise InputError(f"{path}: correlation: allowed: symmetric with unit diagonal")
    if np.linalg.eigvalsh(C).min() < -1e-9:
        raise InputError(
            f"{path}: correlation: not positive semi-definite; allowed: a correlation matrix"
        )
    prov = doc.get("provenance")
    model = prov.get("model") if isinstance(prov, dict) else None
    if model is not None:
        ok = isinstance(model, dict) and isinstance(model.get("eq5_constants"), dict)
        if not ok or not isinstance(model.get("normal_stress_coupling"), bool):
            raise InputError(
                f"{path}: provenance.model: allowed: the block jamctl calibrate writes"
            )
    return names, mean, C * np.outer(sd, sd), model


def admissible_draw(names, theta, base_q, rg_lo: float, rg_hi: float) -> bool:
    """Whether parameters ``theta`` (named ``names``) are in their scene ranges and give an
    admissible model over r_g in [rg_lo, rg_hi] (:mod:`jamctl.model.admissible`)."""
    from jamctl.io.settings import Parameters
    from jamctl.model import admissible

    if not all(Parameters.allowed(n).contains(float(x)) for n, x in zip(names, theta)):
        return False
    q = _q(rg_lo, base_q, names, theta)
    ends = [rg_lo, rg_hi] + ([0.0] if rg_lo < 0 < rg_hi else [])
    return all(admissible.violation(r, q[3:]) is None for r in ends)


def truncated_draws(unc: Uncertainty, base_q, rg_lo, rg_hi, samples: int, seed: int):
    """``samples`` draws of the normal distribution truncated to the admissible set, and the
    probability mass cut off (estimated by the rejected fraction). Refused when the mean is
    inadmissible or more than half the mass lies outside."""
    if not admissible_draw(unc.names, unc.mean, base_q, rg_lo, rg_hi):
        raise InputError(f"{unc.source}: parameters: the mean is outside the admissible set "
                         "(jamctl.model.admissible); allowed: admissible means")  # fmt: skip
    rng = np.random.default_rng(seed)
    kept, tried = [], 0
    while len(kept) < samples and tried < 100 * samples:
        batch = rng.multivariate_normal(unc.mean, unc.cov, size=samples)
        tried += samples
        kept += [th for th in batch if admissible_draw(unc.names, th, base_q, rg_lo, rg_hi)]
    cut = 1.0 - len(kept) / tried
    if cut > 0.5:
        raise InputError(f"{unc.source}: the distribution puts {cut:.0%} of its mass outside the "
                         "admissible set; allowed: at most 50 %")  # fmt: skip
    return np.array(kept[:samples]), cut


def _q(rg, base_q, names, theta) -> np.ndarray:
    """The strain-model q at shape ``rg`` with the named parameters set to ``theta``."""
    q = np.array(base_q, float)
    q[0] = rg
    for n, val in zip(names, theta):
        q[PARAMETERS[n]] = val
    return q


def sample_chunk(job: list) -> list[list]:
    """Boundaries tau_cr^max(r_g) for draws: ``[(rgs, base_q, names, theta), ...]``."""
    from jamctl.solvers.critical_batch import critical_records

    out = []
    for rgs, base_q, names, theta in job:
        q = _q(base_q[0], base_q, names, theta)
        try:
            recs = critical_records(rgs, (), float(q[1]), bool(q[2]), 1e-10, tuple(q[3:]))
            out.append([r["tau_cr_max_ratio"] for r in recs])
        except SolverError as err:  # a draw outside the model's domain: reported, not hidden
            out.append(f"failed: {str(err).splitlines()[0][:160]}")
    return out


def boundary_band(
    rgs, base_q, unc: Uncertainty, samples: int = 200, seed: int = 0, executor="serial",
    scheduler=None, workers=None, quiet=True,
) -> dict:  # fmt: skip
    """Nominal boundary, linearised and sampled bands (module docstring)."""
    from jamctl.solvers.critical_batch import critical_records
    from jamctl.solvers.sensitivity import critical_sensitivities
    from jamctl.solvers.sweep import run_sweep

    rgs = [float(r) for r in rgs]
    q0 = _q(0.0, base_q, unc.names, unc.mean)
    draws, cut = truncated_draws(unc, q0, min(rgs), max(rgs), samples, seed)
    recs = critical_records(rgs, (), float(q0[1]), bool(q0[2]), 1e-10, tuple(q0[3:]))
    nominal = np.array([r["tau_cr_max_ratio"] for r in recs])
    sd_lin = np.empty(len(rgs))
    for k, (rg, rec) in enumerate(zip(rgs, recs)):
        rec = {"gamma_at_max": rec["gamma_at_max"], "gamma_at_min": None, "gamma_cr": {}}
        s = critical_sensitivities(rec, _q(rg, base_q, unc.names, unc.mean), ())["tau_cr_max_ratio"]
        g = np.array([s[n] for n in unc.names])
        sd_lin[k] = float(np.sqrt(g @ unc.cov @ g))
    items = [(rgs, q0.tolist(), unc.names, th.tolist()) for th in draws]
    res = run_sweep(sample_chunk, items, executor, scheduler, workers, chunk=10,
                    label="uncertainty samples", quiet=quiet)  # fmt: skip
    ok = [r for r in res if not isinstance(r, str)]
    failed = [r for r in res if isinstance(r, str)]
    S = np.array(ok)
    return {
        "rg": rgs,
        "nominal": nominal,
        "linear_sd": sd_lin,
        "sample_mean": S.mean(axis=0),
        "sample_sd": S.std(axis=0, ddof=1),
        "sample_q025": np.quantile(S, 0.025, axis=0),
        "sample_q975": np.quantile(S, 0.975, axis=0),
        "samples": len(ok),
        "truncated_mass": cut,
        "failed_samples": failed,
    }


def base_vector(rg: float, mu_s: float, coupling: bool, shape=model.DEFAULT_SHAPE) -> list:
    return [rg, mu_s, 1.0 if coupling else 0.0, *map(float, shape)]
