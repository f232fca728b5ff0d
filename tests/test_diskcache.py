"""jamctl.diskcache: small CasADi Functions stored on disk, keyed by the model's source."""

import os
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest
from conftest import PROBLEMS

from jamctl import diskcache


def _builder(calls):
    def build():
        calls.append(1)
        x = ca.SX.sym("x", 2)
        return ca.Function("probe", [x], [ca.sin(x) * x[0]])

    return build


def test_stored_then_loaded_then_rebuilt_when_corrupted(tmp_path, monkeypatch):
    monkeypatch.setenv("JAMCTL_CACHE_DIR", str(tmp_path))
    calls = []
    f1 = diskcache.function("probe", (1,), _builder(calls))
    (path,) = tmp_path.glob("*.casadi")
    f2 = diskcache.function("probe", (1,), _builder(calls))
    assert calls == [1]  # the second came from the file
    x = np.array([0.3, -2.0])
    np.testing.assert_array_equal(np.array(f2(x)), np.array(f1(x)))
    path.write_text(path.read_text()[:100])  # truncated
    f3 = diskcache.function("probe", (1,), _builder(calls))
    assert calls == [1, 1]
    np.testing.assert_array_equal(np.array(f3(x)), np.array(f1(x)))
    assert ca.Function.deserialize(path.read_text()).name() == "probe"  # replaced
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary file left


def test_off_and_unwritable_directories_just_build(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setenv("JAMCTL_CACHE_DIR", "off")
    assert diskcache.directory() is None
    diskcache.function("probe", (1,), _builder(calls))
    blocked = tmp_path / "file"
    blocked.write_text("not a directory")
    monkeypatch.setenv("JAMCTL_CACHE_DIR", str(blocked / "cache"))
    assert diskcache.function("probe", (1,), _builder(calls)).name() == "probe"
    assert calls == [1, 1]


def test_the_key_covers_arguments_versions_and_the_model_source(monkeypatch):
    k = diskcache.key("cell", "planar", 1.0)
    assert k == diskcache.key("cell", "planar", 1.0)
    assert k not in (diskcache.key("cell", "planar", 1.5), diskcache.key("cell", "full", 1.0))
    diskcache._source_digest.cache_clear()
    monkeypatch.setattr(ca, "__version__", "0.0.0")
    assert diskcache.key("cell", "planar", 1.0) != k
    monkeypatch.undo()
    diskcache._source_digest.cache_clear()
    assert diskcache.key("cell", "planar", 1.0) == k
    sources = [p.name for sub in diskcache.SOURCES for p in (diskcache._PACKAGE / sub).glob("*.py")]
    assert {"equations.py", "strain.py", "layer.py"} <= set(sources)


@pytest.mark.parametrize("scene", ["layered_disordered_band", "fig4_double_reversal"])
def test_outputs_are_the_same_bit_for_bit_cold_warm_and_off(tmp_path, scene):
    def run(cache, out):
        env = {**os.environ, "JAMCTL_CACHE_DIR": str(cache)}
        r = subprocess.run(
            [sys.executable, "-m", "jamctl.cli", "run", str(PROBLEMS / f"{scene}.toml"),
             "--out", str(out), "--quiet", "--set", "cells=16"],
            capture_output=True, text=True, env=env,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
        return (out / "timeseries.csv").read_bytes()

    cache = tmp_path / "cache"
    cold = run(cache, tmp_path / "cold")
    assert any(cache.glob("*.casadi"))
    assert run(cache, tmp_path / "warm") == cold
    assert run("off", tmp_path / "off") == cold
