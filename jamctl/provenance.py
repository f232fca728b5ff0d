"""What produced an output: one ``provenance`` block that every JSON output of jamctl carries.

``{"produced_by": {jamctl, casadi, numpy, python[, scipy]}, "model": {...}, "solver": {...}}``:
the versions, every model constant the computation used (Eq. 5 constants and any factor given
directly, the pressure reading, the rate-magnitude convention, the mu(I) constants and the layer
where they enter) and the solver settings. Built from the values actually run, never from a
scene's description.
"""

from __future__ import annotations

import platform
import sys
from collections.abc import Mapping, Sequence
from typing import Any

#: The pressure readings (MODEL.md, *Pressure*), in words.
PRESSURE = {
    True: "coupled: p from sigma_yy = -sigma_n (normal_stress_coupling = true)",
    False: "p = sigma_n (normal_stress_coupling = false)",
}


def versions() -> dict[str, str]:
    """Versions of jamctl, CasADi, NumPy and Python (and SciPy where the run imported it)."""
    import casadi
    import numpy

    from jamctl import __version__

    out = {"jamctl": __version__, "casadi": casadi.__version__, "numpy": numpy.__version__,
           "python": platform.python_version()}  # fmt: skip
    if "scipy" in sys.modules:
        out["scipy"] = sys.modules["scipy"].__version__
    return out


def model(
    shape: Sequence[float],
    mu_s: float,
    coupling: bool,
    flow: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The model constants of a run: the Eq. (5) shape vector ``shape`` (``SHAPE_VECTOR``) in
    words, ``mu_s`` and the pressure reading; ``flow``: the time-dependent constants where they
    enter (``mu_1``, ``beta``, ``H_over_d``, ``alpha``, ``cells``, ...)."""
    from jamctl.model.equations import RATE_MAGNITUDES, SHAPE_CONSTANTS

    k = [float(x) for x in shape]
    direct = {name: (k[6 + 2 * i] if k[5 + 2 * i] else None)
              for i, name in enumerate(("lambda", "psi", "eta"))}  # fmt: skip
    rate = next(n for n, c in RATE_MAGNITUDES.items() if abs(c - k[11]) < 1e-15)
    out = {
        "eq5_constants": dict(zip(SHAPE_CONSTANTS, k[:5])),
        "eq5_given_directly": direct,
        "rate_magnitude": rate,
        "mu_s": float(mu_s),
        "normal_stress_coupling": bool(coupling),
        "pressure": PRESSURE[bool(coupling)],
    }
    if flow:
        out.update(flow)
    return out


def from_parameters(P: Mapping[str, Any], flow: bool = True) -> dict[str, Any]:
    """:func:`model` of a scene's ``[parameters]`` (``flow``: with mu(I) and the layer)."""
    keys = ("rg", "mu_1", "beta", "H_over_d", "alpha", "cells", "sigma_n")
    extra = {k: P[k] for k in keys} if flow else {"rg": P["rg"]}
    return model(P.shape_vector(), P["mu_s"], P["normal_stress_coupling"], extra)


def block(model_constants: Mapping[str, Any], solver: Mapping[str, Any]) -> dict[str, Any]:
    """The ``provenance`` block: versions, the model constants and the solver settings."""
    return {"produced_by": versions(), "model": dict(model_constants), "solver": dict(solver)}


def scene_keys(model_block: Mapping[str, Any]) -> dict[str, Any]:
    """The scene keys of a ``model`` block (for titles built from what was run)."""
    given = {("lam" if k == "lambda" else k): v
             for k, v in model_block["eq5_given_directly"].items()}  # fmt: skip
    out = {**model_block["eq5_constants"], **given, "mu_s": model_block["mu_s"],
           "normal_stress_coupling": model_block["normal_stress_coupling"],
           "rate_magnitude": model_block["rate_magnitude"]}  # fmt: skip
    for k in ("rg", "mu_1", "beta"):
        if k in model_block:
            out[k] = model_block[k]
    return out


def machine() -> dict[str, Any]:
    """Where a measurement ran: the date (UTC), the machine and the versions (SciPy's too, which
    the benchmarks' peers use even where jamctl's side never imports it)."""
    import os
    import time
    from importlib.metadata import version

    return {
        "scipy": version("scipy"),
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": f"{platform.system()} {platform.machine()}, {os.cpu_count()} cores",
        "processor": platform.processor() or platform.machine(),
        "python_implementation": platform.python_implementation(),
        **versions(),
    }
