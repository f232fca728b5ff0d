"""The peer scripts that jamctl's speed is measured against are what a user would write:
standalone files that import NumPy and SciPy only (and the NumPy model beside them), never
jamctl or CasADi; each runs and answers as jamctl does."""

import ast
import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import jamctl
from jamctl.bench import baselines
from jamctl.bench.startup import SCRIPTS

PEERS = ("scipy_model", "scipy_layer", "scipy_critical", "scipy_calibrate")
ALLOWED = {"csv", "json", "sys", "warnings", "__future__", "numpy", "scipy", "scipy_model"}


@pytest.mark.parametrize("name", PEERS)
def test_peer_imports_numpy_and_scipy_only(name):
    tree = ast.parse((SCRIPTS / f"{name}.py").read_text())
    mods = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
            for a in n.names}  # fmt: skip
    mods |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert mods <= ALLOWED, mods - ALLOWED


def _run_standalone(script: str, *args) -> tuple[dict, list[str]]:
    """Run a peer as a user runs a file, and report the modules it loaded from jamctl/CasADi."""
    code = (
        "import runpy, sys; sys.path.insert(0, sys.argv[1]); sys.argv = sys.argv[2:]; "
        "runpy.run_path(sys.argv[0], run_name='__main__'); "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('jamctl', 'casadi')), "
        "file=sys.stderr)"
    )
    r = subprocess.run([sys.executable, "-c", code, str(SCRIPTS), str(SCRIPTS / script), *args],
                       capture_output=True, text=True, cwd="/")  # fmt: skip
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout), eval(r.stderr.strip().splitlines()[-1])


def test_layer_peer_runs_standalone():
    """(Its strain against jamctl's is measured by ``jamctl bench time-to-answer``, and the model
    it uses is checked against jamctl in ``test_references``.)"""
    out, loaded = _run_standalone("scipy_layer.py", "1", "300", "1.1", "1e-8", "0", "300")
    assert loaded == [] and out["gamma"] > 0 and np.isfinite(out["gamma"])


def test_calibration_peer_runs_standalone_and_finds_the_optimum(tmp_path):
    g = np.linspace(0.0, 10.0, 40)
    truth = {"psi_c": 1.05, "lambda_k": 4.2}
    with open(tmp_path / "d.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["rg", "gamma", "tau_cr_ratio", "sigma"])
        for rg in (0.5, 0.7):
            t, _ = baselines.reversal_curves(rg, g, truth, coupling=False)
            for a, b in zip(g, t):
                w.writerow([rg, repr(float(a)), repr(float(b)), 1e-3])
    out, loaded = _run_standalone("scipy_calibrate.py", str(tmp_path / "d.csv"), "psi_c,lambda_k",
                                  "0.85,5.5", "0.1,1.0", "2.0,20.0", "DOP853", "1e-10")  # fmt: skip
    assert loaded == []
    assert out["theta"] == pytest.approx(truth, rel=1e-6)  # noise-free data: the truth


def test_critical_peer_runs_standalone():
    out, loaded = _run_standalone("scipy_critical.py", "0.5", "0.7", "3", "1.1", "0")
    assert loaded == [] and len(out) == 3
    ref = jamctl.critical_shear(rg=[0.5, 0.6, 0.7], levels=[1.1], normal_stress_coupling=False)
    for a, b in zip(out, ref):
        assert a["tau_cr_max_ratio"] == pytest.approx(b.tau_cr_max_ratio, rel=1e-7)


def test_peer_scripts_are_run_as_files():
    """The bench runs the peers by path (``python .../scipy_layer.py``), not as jamctl modules."""
    from jamctl.bench.startup import _peer

    cmd = _peer("scipy_layer", "1")
    assert Path(cmd[1]).is_file() and "-m" not in cmd


def test_protocol_bench_scenes(tmp_path):
    """The scenes ``jamctl bench protocol`` times: the bundled robust scene without its robust
    table (the nominal design), and with 1, 5, 10, 20 shapes over its range."""
    from jamctl.bench.protocol import COUNTS, variants
    from jamctl.solvers.protocol import robust

    sc = variants(tmp_path)
    assert "robust" not in jamctl.load_scene(sc["nominal"]).protocol
    for n in COUNTS:
        scene = jamctl.load_scene(sc[f"robust_{n}"])
        scen, _ = robust.scenarios(scene, scene.protocol["robust"])
        assert len(scen) == n
