"""Uncertainty of the jamming boundary tau_cr^max(r_g) (issue 15; ``jamctl phase-diagram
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
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jamctl.errors import InputError, SolverError
from jamctl.io import validate as v
from jamctl.model import equations as model
from jamctl.solvers.sensitivity import PARAMETERS

NAMES = ("mu_s", "lambda_k", "psi_c", "psi_k", "eta_c", "eta_k")


@dataclass(frozen=True)
class Uncertainty:
    names: tuple[str, ...]
    mean: np.ndarray
    cov: np.ndarray
    source: str


def load(path: str | Path) -> Uncertainty:
    """Means and covariance from a ``calibration.json`` or an ``[uncertainty]`` TOML file."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: file: no such uncertainty file")
    if path.suffix == ".json":
        try:
            d = json.loads(path.read_text())["parameters"]
        except (json.JSONDecodeError, KeyError, TypeError):
            raise InputError(f"{path}: parameters: allowed: a calibration.json") from None
        names = tuple(d)
        corr = json.loads(path.read_text()).get("correlation")
        sd = [d[n]["stderr"] for n in names]
        if corr is None or any(s is None for s in sd):
            raise InputError(f"{path}: stderr: the fit has no covariance (unidentifiable or no "
                             "dof); allowed: a fit with intervals")  # fmt: skip
        mean = np.array([d[n]["value"] for n in names])
        cov = np.array(corr) * np.outer(sd, sd)
    else:
        try:
            tab = tomllib.loads(path.read_text()).get("uncertainty")
        except tomllib.TOMLDecodeError as e:
            raise InputError(f"{path}: file: not valid TOML ({e})") from None
        if not isinstance(tab, dict) or not tab:
            raise InputError(f"{path}: uncertainty: required, name = [mean, sd]")
        names = tuple(tab)
        mean, sd = [], []
        for n in names:
            val = tab[n]
            if not (isinstance(val, list) and len(val) == 2):
                raise InputError(f"{path}: uncertainty.{n}: allowed: [mean, sd]")
            mean.append(v.number(f"uncertainty.{n}[0]", val[0], v.POSITIVE, str(path)))
            sd.append(v.number(f"uncertainty.{n}[1]", val[1], v.NON_NEGATIVE, str(path)))
        mean, cov = np.array(mean), np.diag(np.square(sd))
    for n in names:
        if n not in NAMES:
            raise InputError(f"{path}: {n}: allowed parameters: {', '.join(NAMES)}")
    return Uncertainty(names, mean, cov, str(path))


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
    recs = critical_records(rgs, (), float(q0[1]), bool(q0[2]), 1e-10, tuple(q0[3:]))
    nominal = np.array([r["tau_cr_max_ratio"] for r in recs])
    sd_lin = np.empty(len(rgs))
    for k, (rg, rec) in enumerate(zip(rgs, recs)):
        rec = {"gamma_at_max": rec["gamma_at_max"], "gamma_at_min": None, "gamma_cr": {}}
        s = critical_sensitivities(rec, _q(rg, base_q, unc.names, unc.mean), ())["tau_cr_max_ratio"]
        g = np.array([s[n] for n in unc.names])
        sd_lin[k] = float(np.sqrt(g @ unc.cov @ g))
    draws = np.random.default_rng(seed).multivariate_normal(unc.mean, unc.cov, size=samples)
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
        "failed_samples": failed,
    }


def base_vector(rg: float, mu_s: float, coupling: bool, shape=model.DEFAULT_SHAPE) -> list:
    return [rg, mu_s, 1.0 if coupling else 0.0, *map(float, shape)]
