"""Shared helpers: scenes written to temporary files, runs cached per session."""

from __future__ import annotations

import functools
from pathlib import Path

import pytest
from hypothesis import settings

# The suite's property tests draw the same examples on every machine and run (a red CI run is
# then a defect that reproduces); `pytest --hypothesis-profile=explore` draws fresh ones.
settings.register_profile("suite", derandomize=True, database=None, print_blob=True)
settings.register_profile("explore", derandomize=False, print_blob=True)
settings.load_profile("suite")

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"


def pytest_configure(config):
    """The suite (and every process it starts) keeps jamctl's disk cache in a directory of its
    own, not in the user's ~/.cache (jamctl/diskcache.py)."""
    import os
    import tempfile

    config._jamctl_cache = tempfile.mkdtemp(prefix="jamctl-cache-")
    os.environ["JAMCTL_CACHE_DIR"] = config._jamctl_cache


def pytest_unconfigure(config):
    import shutil

    shutil.rmtree(getattr(config, "_jamctl_cache", ""), ignore_errors=True)


@pytest.fixture
def write_scene(tmp_path):
    def _write(text: str, name: str = "scene.toml") -> Path:
        p = tmp_path / name
        p.write_text(text)
        return p

    return _write


@functools.cache
def run_bundled(name: str, overrides: tuple = ()):
    """Simulate a bundled scene once per test session: (choice, runs)."""
    from jamctl.io.scene import load_scene
    from jamctl.jobs.simulate import simulate_scene

    scene = load_scene(PROBLEMS / f"{name}.toml", list(overrides))
    return simulate_scene(scene, quiet=True)


def fiberoripy_steady(lam: float, psi: float):
    """The steady orientation of simple shear in +x by a long fiberoripy integration
    (Folgar-Tucker, quadratic closure, xi = lambda, C_I = psi/6): an independent reference."""
    import numpy as np
    from fiberoripy.closures import quadratic_closure
    from fiberoripy.orientation import folgar_tucker_ode
    from scipy.integrate import solve_ivp

    L = np.zeros((3, 3))
    L[0, 1] = 1.0
    D, W = 0.5 * (L + L.T), 0.5 * (L - L.T)

    def rhs(_, y):
        A = y.reshape(3, 3)
        return folgar_tucker_ode(A, quadratic_closure(A), D, W, xi=lam, Ci=psi / 6).ravel()

    sol = solve_ivp(rhs, (0, 600), (np.eye(3) / 3).ravel(), method="LSODA", rtol=1e-11, atol=1e-13)
    return sol.y[:, -1].reshape(3, 3)
