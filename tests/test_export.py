"""Export: saved/loaded identity, compiled C, exact Jacobians vs finite differences, manifest."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from conftest import PROBLEMS

from jamctl.io.export import SHAPE, SHAPE_NAMES
from jamctl.model import equations as model
from jamctl.model import strain

EXAMPLE = Path(__file__).resolve().parents[1] / "jamctl" / "io" / "examples" / "call_tau_cr.c"


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("exp") / "export"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "jamctl.cli",
            "export",
            str(PROBLEMS / "layered_disordered_band.toml"),
            "--out",
            str(out),
            "--check",
            "--set",
            "cells=6",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    return out, json.loads((out / "manifest.json").read_text())


def test_check_report_passes(exported):
    out, man = exported
    c = man["check"]
    assert c["passed"] and c["nonfinite"] == 0
    assert c["max_rel_diff_loaded"] == 0.0
    if shutil.which("cc") or shutil.which("gcc"):
        assert c["max_rel_diff_compiled"] is not None and c["max_rel_diff_compiled"] < 1e-12
    assert c["max_rel_diff_fd"] < 1e-6
    assert c["evaluations"] >= 50


def test_manifest_lists_every_function_and_file(exported):
    out, man = exported
    names = {f["name"] for f in man["functions"]}
    on_disk = {p.stem for p in out.glob("*.casadi")}
    assert names == on_disk
    assert {
        "A_dot",
        "A_dot_jac",
        "stress",
        "stress_jac",
        "tau_cr",
        "tau_cr_jac",
        "dae_residual",
        "dae_jac",
        "dA_dgamma",
        "dF_da",
    } <= names
    assert set(man["files"]) == {p.name for p in out.iterdir()} - {".jamctl-output"}
    assert man["casadi"] == ca.__version__ and man["cells"] == 6
    assert man["parameter_order"]["stress.params"] == [
        "rg", "mu_s", "mu_1", "beta", "d", "rho_s", *SHAPE_NAMES
    ]  # fmt: skip
    assert man["parameter_order"]["dA_dgamma.q"][3:] == SHAPE_NAMES == list(model.SHAPE_VECTOR)


def test_loaded_functions_equal_in_process_model(exported):
    out, _ = exported
    F = ca.Function.load(str(out / "dA_dgamma.casadi"))
    fn = strain.strain_functions("planar")
    a = strain.steady_state(0.4)
    assert np.array_equal(
        np.array(F(a, 1.0, [0.4, 0.38, 1.0, *SHAPE])),
        np.array(fn.rate(a, 1.0, [0.4, 0.38, 1.0, *SHAPE])),
    )
    T = ca.Function.load(str(out / "tau_cr.casadi"))
    A = np.array(model.to_matrix(a, "planar"))
    ref = strain.critical_shear(a, 1.0, 0.4, 0.38, True) * 1000.0
    assert float(T(A, 1.0, 1000.0, [0.4, 0.38, 1.0, *SHAPE])) == pytest.approx(ref, rel=1e-14)


@pytest.mark.skipif(not (shutil.which("cc") or shutil.which("gcc")), reason="no C compiler")
def test_c_program_calls_exported_code(exported, tmp_path):
    out, _ = exported
    cc = shutil.which("cc") or shutil.which("gcc")
    exe = tmp_path / "call"
    assert (out / "call_tau_cr.c").read_text() == EXAMPLE.read_text()
    subprocess.run(
        [
            cc,
            str(out / "call_tau_cr.c"),
            str(out / "jamctl_model.c"),
            "-I",
            str(out),
            "-lm",
            "-o",
            str(exe),
        ],
        check=True,
        capture_output=True,
    )
    val = float(subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout)
    a = np.array([0.7, 0.12, 0.11])
    assert val == pytest.approx(strain.critical_shear(a, 1.0, 0.6, 0.38, True) * 1000, rel=1e-14)


@pytest.mark.parametrize("beta", [0.25, 0.5, 1.0, 2.0])
def test_no_nan_in_exported_jacobians_at_jamming_and_rg_zero(beta):
    from jamctl.io.export import dae_functions, local_functions

    funcs = {e["f"].name(): e["f"] for e in local_functions() + dae_functions(3, "planar", beta)}
    A0 = np.eye(3) / 3
    for rg in (0.0, 0.6):
        J = list(funcs["A_dot_jac"](A0, np.zeros((3, 3)), [rg, *SHAPE]))  # jammed: L = 0
        q = [rg, 0.38, 1.0, beta, 1e-3, 2500, *SHAPE]
        J += list(funcs["stress_jac"](A0, np.zeros((3, 3)), 1.0, q))
        J += list(funcs["tau_cr_jac"](A0, 1.0, 1.0, [rg, 0.38, 1.0, *SHAPE]))
        a = np.tile([1 / 3, 1 / 3, 0.0], 3)
        prm = np.r_[np.zeros(3), np.full(3, rg), [0.38, 45.2, 10.0, 1.0, 1.0], SHAPE]
        J += list(funcs["dae_jac"](a, np.tile([1.0, 0.0], 3), 0.0, [0.1, 1.0], prm))
        for M in J:
            assert np.all(np.isfinite(np.array(ca.densify(ca.DM(M)))))


def test_compile_level_and_off(exported, tmp_path):
    """``--compile``: the optimisation level is the manifest's; ``off`` writes the C source
    without a library (and the check compares the CasADi files alone)."""
    import jamctl

    out, man = exported
    if man["compiled"]["compiler"]:
        assert man["compiled"]["flags"] == "-O2" and (out / "jamctl_model.so").is_file()
    res = jamctl.export("fig4_double_reversal", tmp_path / "off", compile="off", check=True)
    comp = res.data["compiled"]
    assert comp == {"compiler": None, "library": None, "flags": None, "why_not": "--compile off"}
    assert (tmp_path / "off" / "jamctl_model.c").is_file()
    assert not (tmp_path / "off" / "jamctl_model.so").exists()
    assert res.data["check"]["passed"] and res.data["check"]["max_rel_diff_compiled"] is None
    if shutil.which("cc") or shutil.which("gcc"):
        o0 = jamctl.export("fig4_double_reversal", compile="O0", check=True).data
        assert o0["compiled"]["flags"] == "-O0" and o0["check"]["max_rel_diff_compiled"] < 1e-12
    with pytest.raises(jamctl.InputError, match="compile: 'O9' is not allowed; allowed: O2"):
        jamctl.export("fig4_double_reversal", compile="O9")


def test_quiet_export_prints_nothing_and_writes_everything(tmp_path):
    """``--quiet`` as on every command that writes files: no summary, no check line (a passed
    check), the same files."""
    out = tmp_path / "q"
    r = subprocess.run([sys.executable, "-m", "jamctl", "export", "fig4_double_reversal", "--out",
                        str(out), "--format", "casadi", "--check", "--quiet"],
                       capture_output=True, text=True, timeout=600)  # fmt: skip
    assert r.returncode == 0 and r.stderr == "" and r.stdout == "", r.stderr
    man = json.loads((out / "manifest.json").read_text())
    assert man["check"]["passed"] and {f["name"] for f in man["functions"]} == {
        p.stem for p in out.glob("*.casadi")
    }
