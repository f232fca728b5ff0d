"""The jamctl command: outputs of a run, and one-line errors for every bad-input class."""

import json
import os
import subprocess
import sys

import pytest
from conftest import PROBLEMS

from jamctl.api import SHAPE_KEYS

GOOD = """
description = "ok"
[parameters]
rg = 0.6
[loading]
levels = [1.3]
reversal_times = [0.0]
t_end = 100.0
"""


def jamctl(*args, env=None):
    return subprocess.run(
        [sys.executable, "-m", "jamctl.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=600,
        env=None if env is None else {**os.environ, **env},
    )


def test_run_writes_summary_csv_and_plots(tmp_path):
    out = tmp_path / "out"
    r = jamctl(
        "run",
        PROBLEMS / "fig4_double_reversal.toml",
        "--out",
        out,
        "--set",
        "rg=0.6",
        "--set",
        "output_dt=10",
        "--quiet",
    )
    assert r.returncode == 0, r.stderr
    summ = json.loads((out / "summary.json").read_text())
    assert summ["model"] == "homogeneous" and summ["model_cells"] == 1
    assert set(summ["parameters"]) == {
        "rg",
        "mu_s",
        "mu_1",
        "beta",
        "H_over_d",
        "alpha",
        "normal_stress_coupling",
        "cells",
        *SHAPE_KEYS,
    }
    keys = {
        "label",
        "tau_b_ratio",
        "jammed",
        "t_jam",
        "gamma_jam",
        "t_unjam",
        "steady_shear_rate",
        "min_shear_rate",
        "final_shear_rate",
        "wall_s",
    }
    for c in summ["cases"]:
        assert keys <= set(c)
    assert [c["tau_b_ratio"] for c in summ["cases"]] == [1.1, 1.13]
    header = (out / "timeseries.csv").read_text().splitlines()[0]
    assert header.startswith("case,t_hat,tau_b_ratio,shear_rate,gamma")
    assert (out / "rate_strain.png").stat().st_size > 1000


def test_set_overrides_and_model_forcing(tmp_path, write_scene):
    p = write_scene(GOOD)
    out = tmp_path / "o"
    r = jamctl(
        "run",
        p,
        "--out",
        out,
        "--model",
        "layered",
        "--set",
        "cells=4",
        "--set",
        "normal_stress_coupling=false",
        "--quiet",
    )
    assert r.returncode == 0, r.stderr
    summ = json.loads((out / "summary.json").read_text())
    assert summ["model"] == "layered" and summ["model_cells"] == 4
    assert summ["parameters"]["normal_stress_coupling"] is False
    assert (out / "fields.csv").exists()


BAD = [
    ("unknown key", GOOD.replace("rg = 0.6", "rg = 0.6\nfoo = 1"), "parameters.foo"),
    ("wrong type", GOOD.replace("rg = 0.6", 'rg = "big"'), "parameters.rg"),
    ("rg outside (-1, 1)", GOOD.replace("rg = 0.6", "rg = 1.0"), "parameters.rg"),
    ("sigma_n <= 0", GOOD.replace("rg = 0.6", "rg = 0.6\nsigma_n = 0"), "parameters.sigma_n"),
    ("negative tolerance", GOOD + "[solver]\nreltol = -1e-6\n", "solver.reltol"),
    ("negative time", GOOD.replace("t_end = 100.0", "t_end = -5.0"), "loading.t_end"),
    (
        "schedule out of order",
        """
description = "x"
[[cases]]
pre = -1.2
schedule = [[0, 1.2], [50, 1.2], [20, 1.3]]
""",
        "cases[0].schedule",
    ),
    ("no description", GOOD.replace('description = "ok"', ""), "description"),
    ("not TOML", "description = \n[[", "file"),
]


@pytest.mark.parametrize("what,text,key", BAD, ids=[b[0] for b in BAD])
def test_bad_input_is_one_line_exit_2_no_output(tmp_path, write_scene, what, text, key):
    p = write_scene(text)
    out = tmp_path / "never"
    r = jamctl("run", p, "--out", out)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert str(p) in lines[0] and key in lines[0]
    assert "Traceback" not in r.stderr
    assert not out.exists()
    assert not any(x.name.startswith(".never") for x in tmp_path.iterdir())


def test_missing_file_and_bad_override(tmp_path, write_scene):
    r = jamctl("run", tmp_path / "nope.toml", "--out", tmp_path / "o")
    assert r.returncode == 2 and "nope.toml" in r.stderr and "file" in r.stderr
    r = jamctl("run", write_scene(GOOD), "--out", tmp_path / "o", "--set", "zeta=1")
    assert r.returncode == 2 and "zeta" in r.stderr and "allowed" in r.stderr
    r = jamctl("run", write_scene(GOOD), "--out", tmp_path / "o", "--set", "rg=3")
    assert r.returncode == 2 and "parameters.rg" in r.stderr
    assert not (tmp_path / "o").exists()


def test_solver_failure_is_reported_not_hidden(tmp_path, write_scene):
    """An impossible tolerance budget: the run fails with a message naming the solve."""
    p = write_scene(GOOD + "[solver]\nreltol = 1e-15\nabstol = 1e-300\n")
    r = jamctl("run", p, "--out", tmp_path / "o", "--quiet")
    assert r.returncode == 3 and "IDAS" in r.stderr and "t_hat" in r.stderr
    assert not (tmp_path / "o").exists()


def test_internal_error_is_one_line_exit_70_traceback_with_debug(monkeypatch, capsys):
    """A bug (any exception that is not a JamctlError) never reaches the user as a traceback."""
    from jamctl import cli

    def broken(args):
        raise ZeroDivisionError("float division by zero")

    monkeypatch.setitem(cli.COMMANDS, "critical", broken)
    monkeypatch.delenv(cli.DEBUG_ENV, raising=False)
    assert cli.main(["critical", "--rg", "0.6"]) == cli.EX_SOFTWARE == 70
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("jamctl: internal error: ZeroDivisionError: float division by zero")
    assert cli.main(["critical", "--rg", "0.6", "--debug"]) == 70
    assert "Traceback" in capsys.readouterr().err
    monkeypatch.setenv(cli.DEBUG_ENV, "1")
    assert cli.main(["--debug", "critical", "--rg", "0.6"]) == 70
    assert "Traceback" in capsys.readouterr().err


def test_conventions_version_usage_and_suggestions():
    from jamctl import __version__

    r = jamctl("--version")
    assert r.returncode == 0 and r.stdout.startswith(f"jamctl {__version__} (CasADi ")
    bare = subprocess.run([sys.executable, "-m", "jamctl"], capture_output=True, text=True)
    assert bare.returncode == 0 and bare.stdout.startswith("usage: jamctl")
    r = jamctl("critical", "--rg", "0.6", "--lvels", "1.1")
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert r.stderr.startswith("jamctl: error: ") and "jamctl: error: jamctl" not in r.stderr
    assert "did you mean --levels?" in r.stderr and "jamctl critical --help" in r.stderr
    r = jamctl("protocl", "problems/protocol_least_work.toml")
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert "unknown command 'protocl'; did you mean protocol?; allowed: run, " in r.stderr


@pytest.mark.parametrize(
    "args, what",
    [
        (["critical", "--rg", "0.6", "--sensitivities"], "--sensitivities: only with --json"),
        (["run", PROBLEMS / "fig4_double_reversal.toml", "--out", "never", "--set",
          "protocol.margin=0.1"], 'applies to kind = "protocol" scenes only'),
        (["export", PROBLEMS / "fig4_double_reversal.toml", "--out", "never", "--model",
          "layered", "--set", "cells=100000"], "work bound: 100000 cells"),
        (["phase-diagram", "--executor", "processes", "--workers", "0", "--out", "never"],
         "workers: 0 is out of range"),
        (["critical", "--rg", "0.6", "--levels", "1.1,1.10"], "--levels: 1.1 is given twice"),
        (["calibrate", "letter_fit", "--out", "never", "--set", "calibrate.starts=500"],
         "work bound: calibrate.starts = 500 (at most 64)"),
        (["protocol", "protocol_robust", "--out", "never", "--set",
          "protocol.robust={rg_range=[0.5,0.7,40]}"], "robust scenarios = 40 (at most 25)"),
        (["phase-diagram", "--uncertainty", PROBLEMS / "letter_fit.toml", "--samples", "9000",
          "--out", "never"], "samples = 9e+03 (at most 5e+03)"),
    ],
)  # fmt: skip
def test_options_that_would_be_ignored_or_unbounded_are_refused(args, what):
    r = jamctl(*args)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and what in r.stderr, r.stderr


def test_unreachable_dask_scheduler_is_one_line(tmp_path):
    pytest.importorskip("dask.distributed")
    r = jamctl(
        "phase-diagram",
        "--points",
        "3",
        "--level-points",
        "2",
        "--gamma0-points",
        "1",
        "--executor",
        "dask",
        "--scheduler",
        "tcp://127.0.0.1:9",
        "--out",
        tmp_path / "o",
        env={"DASK_JAMCTL__SCHEDULER_TIMEOUT": "1s"},  # Dask's config; 10 s by default
    )
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "--scheduler tcp://127.0.0.1:9: cannot be reached" in r.stderr
    assert "Timed out trying to connect to tcp://127.0.0.1:9 after 1 s" in r.stderr


def test_a_robust_design_that_fails_verification_is_exit_4_in_one_line(capsys):
    """Its protocol.json has per-scenario verification only (it used to raise KeyError)."""
    from jamctl.cli import _protocol_status

    res = {
        "solver": {"status": "Solve_Succeeded"},
        "verified": False,
        "scenarios": [
            {"label": "rg=0.5", "verified": False, "min_margin": -0.01, "jammed": True},
            {"label": "rg=0.6", "verified": True, "min_margin": 0.02, "jammed": False},
        ],
    }
    assert _protocol_status(res) == 4
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "on 1 of 2 scenarios: rg=0.5 (min margin -0.01" in err


def test_booleans_in_any_case():
    from jamctl.io.overrides import parse_override

    assert parse_override("normal_stress_coupling=False") == ("normal_stress_coupling", False)
    assert parse_override("sensitivities=TRUE") == ("sensitivities", True)
    r = jamctl("critical", "--rg", "0.6", "--set", "normal_stress_coupling=False", "--json")
    assert r.returncode == 0 and json.loads(r.stdout)[0]["normal_stress_coupling"] is False


def test_scenes_lists_and_copies_and_names_what_is_missing(tmp_path, capsys):
    from jamctl.cli import main

    assert main(["scenes"]) == 0
    listed = capsys.readouterr().out.splitlines()
    assert len(listed) == len(list(PROBLEMS.glob("*.toml")))
    assert main(["scenes", "copy", "fig5_no_jam", str(tmp_path / "mine")]) == 0
    copied = tmp_path / "mine" / "fig5_no_jam.toml"
    assert copied.read_bytes() == (PROBLEMS / "fig5_no_jam.toml").read_bytes()
    capsys.readouterr()
    for argv, says in ((["copy", "fig5_no_jam"], "no DIR given"),
                       (["copy", "nope", str(tmp_path)], "'nope' is not a bundled scene"),
                       (["copy", "fig5_no_jam", str(tmp_path / "mine")], "exists"),
                       (["copy", "fig5_no_jam", str(copied)], "is a file"),
                       (["list", "x"], "list takes no arguments")):  # fmt: skip
        assert main(["scenes", *argv]) == 2
        err = capsys.readouterr().err
        assert says in err and len(err.strip().splitlines()) == 1, err


def test_a_scene_that_is_a_fifo_or_a_device_is_named_so(tmp_path, capsys):
    from jamctl.cli import main

    os.mkfifo(tmp_path / "scene.toml")
    for path in (tmp_path / "scene.toml", "/dev/null"):
        assert main(["run", str(path), "--out", str(tmp_path / "o")]) == 2
        assert "file: not a regular file" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_a_folder_named_like_a_bundled_scene_does_not_hide_it(tmp_path, monkeypatch):
    """`jamctl run fig5_no_jam --out fig5_no_jam`, run twice: the second run once read the
    first one's output folder as the scene ("is a directory")."""
    from jamctl.io.scene import BUNDLED, resolve

    monkeypatch.chdir(tmp_path)
    (tmp_path / "fig5_no_jam").mkdir()
    assert resolve("fig5_no_jam") == BUNDLED / "fig5_no_jam.toml"
    (tmp_path / "fig5_no_jam.toml").write_text("mine")
    assert resolve("fig5_no_jam.toml").read_text() == "mine"  # a file of that name wins
