"""Adversarial input across all six commands: each case asserts the exit status, exactly one line
on stderr, no traceback, no output directory created or changed, no file of the user's deleted.

Cases run ``jamctl.cli.main`` in process (the same code path as the command; a few also as a real
process) so that 60+ cases take seconds.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from jamctl.cli import main
from jamctl.io.output import write_marker

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"

SIM = """description = "adversarial"
[parameters]
{params}
[solver]
{solver}
[loading]
levels = {levels}
reversal_times = {times}
t_end = {t_end}
"""


def sim(params="", solver="", levels="[1.1]", times="[0.0]", t_end="100.0") -> str:
    return SIM.format(params=params, solver=solver, levels=levels, times=times, t_end=t_end)


def protocol(**keys) -> str:
    text = (PROBLEMS / "protocol_least_work.toml").read_text()
    lines = []
    for line in text.splitlines():
        k = line.split("=")[0].strip()
        if k in keys:
            continue
        lines.append(line)
    lines += [f"{k} = {v}" for k, v in keys.items()]
    return "\n".join(lines) + "\n"


CASES = {
    # ---- run: non-finite and out-of-range scene values -----------------------------------
    "t_end inf": (sim(t_end="inf"), [], "loading.t_end"),
    "t_end nan": (sim(t_end="nan"), [], "loading.t_end"),
    "t_end before a reversal": (
        sim(times="[0.0, 200.0]"),
        [],
        "loading.t_end: 100; allowed: after the last of loading.reversal_times (200)",
    ),
    "a level that cannot flow before the reversal": (
        sim(levels="[1.1, 0.5]"),
        [],
        "loading.levels[1]: 0.5; allowed: > 1 (the steady shear",
    ),
    "a pre-shear that cannot flow": (
        SIM.split("[loading]")[0].format(params="", solver="")
        + "[[cases]]\npre = -0.9\nschedule = [[0.0, 1.2], [100.0, 1.2]]\n",
        [],
        "cases[0].pre: -0.9; allowed: |pre| > 1",
    ),
    "two cases of one label": (
        SIM.split("[loading]")[0].format(params="", solver="")
        + "[[cases]]\nlabel = 'a'\npre = -1.2\nschedule = [[0.0, 1.2], [100.0, 1.2]]\n"
        + "[[cases]]\nlabel = 'a'\npre = -1.2\nschedule = [[0.0, 1.3], [100.0, 1.3]]\n",
        [],
        "cases.label: 'a' is given twice; allowed: distinct labels",
    ),
    "labels that name the same files": (
        SIM.split("[loading]")[0].format(params="", solver="")
        + "[[cases]]\nlabel = 'a/b'\npre = -1.2\nschedule = [[0.0, 1.2], [100.0, 1.2]]\n"
        + "[[cases]]\nlabel = 'a_b'\npre = -1.2\nschedule = [[0.0, 1.3], [100.0, 1.3]]\n",
        [],
        "cases.label: 'a_b' names the same files as 'a/b'",
    ),
    "one [cases] table where [[cases]] tables are meant": (
        SIM.split("[loading]")[0].format(params="", solver="")
        + "[cases]\nlabel = 'a'\npre = -1.2\nschedule = [[0.0, 1.2], [100.0, 1.2]]\n",
        [],
        "cases: must be an array of tables, one [[cases]] per case",
    ),
    "a schedule of one instant": (
        SIM.split("[loading]")[0].format(params="", solver="")
        + "[[cases]]\nlabel = 'a'\npre = -1.2\nschedule = [[0.0, 1.2]]\n",
        [],
        "cases[0].schedule: ends at t_hat = 0",
    ),
    "a tensor that the initial state ignores": (
        sim().replace(
            "[solver]",
            "[initial]\nstate = 'steady'\nA = [[0.5, 0, 0], [0, 0.3, 0], [0, 0, 0.2]]\n[solver]",
        ),
        [],
        'initial.A: given with state = "steady", which ignores it',
    ),
    "a band's disorder without a band": (
        sim().replace("[solver]", "[initial]\nband_disorder = 0.5\n[solver]"),
        [],
        "initial.band_disorder: given with band_width = 0 (no band), which ignores it",
    ),  # it ran the uniform layer, silently
    "a band narrower than the grid": (  # 1e-8 at 16 cells: every cell weight 0, no band ran
        sim(params="cells = 16").replace(
            "[solver]", "[initial]\nband_width = 1e-8\nband_disorder = 0.5\n[solver]"
        ),
        [],
        "initial.band_width: 1e-08 is narrower than the grid resolves (no cell centre within it",
    ),
    "a band's shape without a band, in a control plant": (
        (PROBLEMS / "control_layered.toml").read_text().replace("band_width", "# band_width"),
        [],
        "initial.band_disorder: given with band_width = 0 (no band), which ignores it",
    ),
    "a tensor of trace 1 + 1e-7": (
        sim().replace(
            "[solver]",
            "[initial]\nstate = 'tensor'\nA = [[0.5, 0, 0], [0, 0.3, 0], [0, 0, 0.2000001]]\n"
            "[solver]",
        ),
        [],
        "initial.A: trace 1.0000001; allowed: trace 1 (to 1e-9)",
    ),  # it said "trace 1; allowed: trace 1"
    "an orientation curve with a steady-state column": (
        (PROBLEMS / "letter_fit.toml").read_text().split("[[data]]")[0]
        + "[[data]]\nkind = 'orientation_curve'\nrg = 0.6\ngamma = [0.1, 1.0, 2.0, 3.0]\n"
        + "A_p_ratio = [1.0, 0.98, 0.97, 0.97]\nA_xx = [0.6, 0.7, 0.7, 0.7]\n",
        [],
        "data[0]: mixes the curve's columns (gamma, A_p_ratio) with the steady state's (A_xx)",
    ),  # the A_xx column was silently ignored
    "mu_1 inf": (sim(params="mu_1 = inf"), [], "parameters.mu_1"),
    "H_over_d -inf": (sim(params="H_over_d = -inf"), [], "parameters.H_over_d"),
    "beta nan": (sim(params="beta = nan"), [], "parameters.beta"),
    "mu_s zero": (sim(params="mu_s = 0.0"), [], "parameters.mu_s"),
    "alpha inf": (sim(params="alpha = inf"), [], "parameters.alpha"),
    "rg one": (sim(params="rg = 1.0"), [], "parameters.rg"),
    "sigma_n negative": (sim(params="sigma_n = -1.0"), [], "parameters.sigma_n"),
    "cells float": (sim(params="cells = 1.5"), [], "parameters.cells"),
    "coupling string": (
        sim(params='normal_stress_coupling = "yes"'),
        [],
        "parameters.normal_stress_coupling",
    ),
    "reltol inf": (sim(solver="reltol = inf"), [], "solver.reltol"),
    "abstol nan": (sim(solver="abstol = nan"), [], "solver.abstol"),
    "output_dt zero": (sim(solver="output_dt = 0.0"), [], "solver.output_dt"),
    "jam fraction inf": (sim(solver="jam_rate_fraction = inf"), [], "solver.jam_rate_fraction"),
    "strain_tol nan": (sim(solver="strain_tol = nan"), [], "solver.strain_tol"),
    "level inf": (sim(levels="[inf]"), [], "loading.levels[0]"),
    "level nan": (sim(levels="[1.1, nan]"), [], "loading.levels[1]"),
    "reversal nan": (sim(times="[nan]"), [], "loading.reversal_times[0]"),
    "schedule t inf": (
        'description = "x"\n[[cases]]\npre = -1.1\nschedule = [[0.0, 1.1], [inf, 1.1]]\n',
        [],
        "cases[0].schedule[1].t_hat",
    ),
    "schedule level nan": (
        'description = "x"\n[[cases]]\npre = -1.1\nschedule = [[0.0, nan], [10.0, 1.1]]\n',
        [],
        "cases[0].schedule[0].level",
    ),
    "unknown key": (sim(params="rgg = 0.5"), [], "parameters.rgg"),
    "initial A nan": (
        sim() + '[initial]\nstate = "tensor"\n'
        "A = [[nan, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 0.5]]\n",
        [],
        "initial.A[0][0]",
    ),
    "initial A missing": (sim() + '[initial]\nstate = "tensor"\n', [], "initial.A"),
    "band_rg inf": (sim() + "[initial]\nband_width = 0.2\nband_rg = inf\n", [], "initial.band_rg"),
    "accuracy bad": (sim(solver='accuracy = "ultra"'), [], "solver.accuracy"),
    # ---- run: work bounds ----------------------------------------------------------------
    "t_end 1e300": (sim(t_end="1e300"), [], "work bound"),
    "output_dt 1e-300": (sim(solver="output_dt = 1e-300"), [], "work bound"),
    "cells 100000": (
        sim(params="cells = 100000") + "[initial]\nband_width = 0.2\nband_disorder = 0.5\n",
        [],
        "work bound",
    ),
    # ---- run: --set and flags --------------------------------------------------------------
    "set rg nan": (sim(), ["--set", "rg=nan"], "parameters.rg"),
    "set mu_1 inf": (sim(), ["--set", "mu_1=inf"], "parameters.mu_1"),
    "set cells 0": (sim(), ["--set", "cells=0"], "parameters.cells"),
    "set unknown": (sim(), ["--set", "bogus=1"], "--set bogus"),
    "set no equals": (sim(), ["--set", "rg"], "--set rg"),
    "model on critical": (
        'description = "c"\nkind = "critical"\n',
        ["--model", "layered"],
        "--model",
    ),
    "force on protocol": (protocol(), ["--force"], "--force"),
    "unknown flag": (sim(), ["--bogus"], "unrecognized"),
}


@pytest.fixture(autouse=True)
def _restore_signals():
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, h in saved.items():
        signal.signal(s, h)


def _snapshot(d: Path) -> dict:
    return {str(p.relative_to(d)): p.stat().st_mtime_ns for p in d.rglob("*")}


def _check(capsys, argv, cwd: Path, status: int, needle: str):
    before = _snapshot(cwd)
    rc = main(argv)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == status, err
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert needle in lines[0], lines[0]
    assert _snapshot(cwd) == before  # nothing created, changed or deleted (no staging debris)
    return lines[0]


@pytest.mark.parametrize("name", list(CASES))
def test_run_rejects(name, tmp_path, capsys):
    text, extra, needle = CASES[name]
    scene = tmp_path / "scene.toml"
    scene.write_text(text)
    _check(capsys, ["run", str(scene), "--out", str(tmp_path / "o"), *extra], tmp_path, 2, needle)


SCENE = str(PROBLEMS / "fig4_double_reversal.toml")
FLAG_CASES = {
    "critical levels inf": (["critical", "--rg", "0.6", "--levels", "inf"], "--levels"),
    "critical levels nan": (["critical", "--rg", "0.6", "--levels", "1.1,nan"], "--levels"),
    "critical levels zero": (["critical", "--rg", "0.6", "--levels", "0"], "--levels"),
    "critical levels negative": (["critical", "--rg", "0.6", "--levels", "-1"], "--levels"),
    "critical levels empty item": (["critical", "--rg", "0.6", "--levels", "1.1,"], "--levels"),
    "critical rg empty": (["critical", "--rg", ""], "--rg"),
    "critical rg 1.5": (["critical", "--rg", "1.5"], "--rg"),
    "critical rg word": (["critical", "--rg", "abc"], "--rg"),
    "critical rg inf": (["critical", "--rg", "-inf"], "--rg"),
    "critical set rg": (["critical", "--rg", "0.6", "--set", "rg=0.5"], "--set rg"),
    "critical set mu_s nan": (["critical", "--rg", "0.6", "--set", "mu_s=nan"], "mu_s"),
    "critical tol nan": (["critical", "--rg", "0.6", "--tol", "nan"], "--tol"),
    "critical tol big": (["critical", "--rg", "0.6", "--tol", "0.5"], "--tol"),
    "phase gamma0-points 0": (["phase-diagram", "--gamma0-points", "0"], "--gamma0-points"),
    "phase gamma0-max -5": (["phase-diagram", "--gamma0-max", "-5"], "--gamma0-max"),
    # a grid of 17 pre-shears all at 0 (once exit 0 with 17 identical rows)
    "phase gamma0-max 0": (["phase-diagram", "--gamma0-max", "0"], "--gamma0-max: 0 is not"),
    "phase workers 0": (["phase-diagram", "--executor", "processes", "--workers", "0"], "workers"),
    "phase workers serial": (["phase-diagram", "--workers", "2"], "--workers"),
    "phase scheduler serial": (
        ["phase-diagram", "--scheduler", "tcp://127.0.0.1:1"],
        "--scheduler",
    ),
    "bench shapes on work-precision": (["bench", "--shapes", "10"], "--shapes"),
    "bench quick on critical": (["bench", "critical", "--quick"], "--quick"),
    "phase points 1": (["phase-diagram", "--points", "1"], "--points"),
    "phase level-min nan": (["phase-diagram", "--level-min", "nan"], "--level-min"),
    "phase rg order": (["phase-diagram", "--rg-min", "0.9", "--rg-max", "0.1"], "--rg-max"),
    # an inadmissible shape named by the command's flags, not by the API function
    "critical eta over 1": (["critical", "--rg", "0.999999"], "--rg, --set: eta = 1.0000"),
    "phase points huge": (["phase-diagram", "--points", "100000"], "work bound"),
    "phase set rg": (["phase-diagram", "--set", "rg=0.2"], "--set rg"),
    "bench repeats 0": (["bench", "--repeats", "0"], "--repeats"),
    "bench shapes 1": (["bench", "critical", "--shapes", "1"], "--shapes"),
    "bench shapes on letter": (["bench", "letter", "--shapes", "3"], "--shapes"),
    "bench repeats on jamming": (["bench", "jamming", "--repeats", "2"], "--repeats"),
    "samples without uncertainty": (["phase-diagram", "--samples", "5"], "--samples"),
    "bench repeats word": (["bench", "--repeats", "x"], "--repeats"),
    "export format": (["export", SCENE, "--format", "fortran"], "--format"),
    "export set cells 0": (["export", SCENE, "--set", "cells=0"], "parameters.cells"),
    "export missing scene": (["export", "nope.toml"], "no such scene file"),
    "protocol on simulate scene": (["protocol", SCENE], "kind"),
    # an internal error (ProcessPoolExecutor's ValueError) until every sweep checked --workers
    "calibrate workers 0": (
        ["calibrate", "letter_fit", "--executor", "processes", "--workers", "0"],
        "--workers: 0 is out of range; allowed: an integer in [1, 256]",
    ),
    "control workers -2": (
        [
            "control",
            "control_mismatch",
            "--plants",
            "2",
            "--executor",
            "processes",
            "--workers",
            "-2",
        ],
        "--workers: -2 is out of range",
    ),  # fmt: skip
}


@pytest.mark.parametrize("name", list(FLAG_CASES))
def test_flags_rejected(name, tmp_path, capsys):
    argv, needle = FLAG_CASES[name]
    if argv[0] != "critical":
        argv = [*argv, "--out", str(tmp_path / "o")]
    _check(capsys, argv, tmp_path, 2, needle)


PROTOCOL_CASES = {
    "margin inf": ({"margin": "inf"}, "protocol.margin"),
    "rate_max nan": ({"rate_max": "nan"}, "protocol.rate_max"),
    "final_time inf": ({"final_time": "inf"}, "protocol.final_time"),
    "final_time word": ({"final_time": '"soon"'}, "protocol.final_time"),
    "goal_strain negative": ({"goal_strain": "-1.0"}, "protocol.goal_strain"),
    "level_max nan": ({"level_max": "nan"}, "protocol.level_max"),
    "intervals float": ({"intervals": "40.5"}, "protocol.intervals"),
    "T_max with a fixed time": (  # ignored
        {"T_max": "100.0"},
        'protocol.T_max: applies with final_time = "free" only',
    ),
    "a verification that checks nothing": (  # verify_slack = 1e300 verified anything
        {"verify_slack": "0.5"},
        "protocol.verify_slack: 0.5 is out of range; allowed: a finite number in [0, 0.1]",
    ),
    "two goals": (  # goal_strain was silently replaced by the orientation goal
        {"goal_strain": "5.0", "goal_orientation_tol": "1e-3"},
        "protocol.goal_strain: given with goal_orientation_tol, which replaces it",
    ),
}


@pytest.mark.parametrize("name", list(PROTOCOL_CASES))
def test_protocol_rejects(name, tmp_path, capsys):
    keys, needle = PROTOCOL_CASES[name]
    scene = tmp_path / "p.toml"
    scene.write_text(protocol(**keys))
    _check(capsys, ["protocol", str(scene), "--out", str(tmp_path / "o")], tmp_path, 2, needle)


# ---- files ------------------------------------------------------------------------------------
def test_scene_is_directory(tmp_path, capsys):
    (tmp_path / "d.toml").mkdir()
    _check(
        capsys,
        ["run", str(tmp_path / "d.toml"), "--out", str(tmp_path / "o")],
        tmp_path,
        2,
        "is a directory",
    )


def test_scene_empty(tmp_path, capsys):
    (tmp_path / "e.toml").write_text("")
    _check(
        capsys,
        ["run", str(tmp_path / "e.toml"), "--out", str(tmp_path / "o")],
        tmp_path,
        2,
        "description",
    )


def test_scene_huge(tmp_path, capsys):
    (tmp_path / "h.toml").write_text('description = "x"\n' + "# pad\n" * 400000)
    _check(
        capsys, ["run", str(tmp_path / "h.toml"), "--out", str(tmp_path / "o")], tmp_path, 2, "MiB"
    )


def test_scene_deeply_nested(tmp_path, capsys):
    (tmp_path / "n.toml").write_text('description = "x"\nparameters = ' + "[" * 5000 + "]" * 5000)
    _check(
        capsys,
        ["run", str(tmp_path / "n.toml"), "--out", str(tmp_path / "o")],
        tmp_path,
        2,
        "n.toml",
    )


@pytest.mark.parametrize("setting", ["psi_c=1e-300", "psi_k=1e300"])
def test_no_steady_state_is_one_line_without_casadi_warnings(setting):
    """psi ~ 0 (no relaxation towards isotropy): Newton's iterates turn NaN and the steady state
    does not exist. CasADi's rootfinder printed a WARNING line per evaluation (to the process's
    stderr, past Python) before jamctl's one-line solver failure."""
    r = subprocess.run([sys.executable, "-m", "jamctl", "critical", "--rg", "0.6", "--set",
                        setting], capture_output=True, text=True, timeout=300)  # fmt: skip
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 3 and len(lines) == 1, r.stderr
    assert lines[0].startswith("jamctl: solver failure: steady state: Newton did not converge")


def test_scene_not_utf8(tmp_path, capsys):
    (tmp_path / "b.toml").write_bytes(b'description = "\xff\xfe"\n')
    _check(
        capsys,
        ["run", str(tmp_path / "b.toml"), "--out", str(tmp_path / "o")],
        tmp_path,
        2,
        "not UTF-8 text (byte 15); allowed: a UTF-8 TOML file",
    )


def test_a_scene_saved_with_a_utf8_byte_order_mark_runs(tmp_path):
    """Some editors begin UTF-8 files with a byte-order mark; TOML's parser refuses it at
    line 1, column 1. A scene (and an uncertainty file) is read as UTF-8 with or without it."""
    import jamctl

    text = (PROBLEMS / "fig4_double_reversal.toml").read_text(encoding="utf-8")
    (tmp_path / "bom.toml").write_bytes(b"\xef\xbb\xbf" + text.encode())
    assert jamctl.load_scene(tmp_path / "bom.toml").description.startswith(text.split('"')[1])


# ---- --out targets ----------------------------------------------------------------------------
def test_out_is_a_file(tmp_path, capsys):
    (tmp_path / "f").write_text("mine")
    _check(capsys, ["run", SCENE, "--out", str(tmp_path / "f")], tmp_path, 2, "is a file")
    assert (tmp_path / "f").read_text() == "mine"


def test_out_under_a_file(tmp_path, capsys):
    (tmp_path / "f").write_text("mine")
    _check(capsys, ["run", SCENE, "--out", str(tmp_path / "f" / "sub")], tmp_path, 2, "is a file")


def test_out_foreign_directory_refused(tmp_path, capsys):
    own = tmp_path / "thesis"
    own.mkdir()
    (own / "chapter1.tex").write_text("precious")
    _check(capsys, ["run", SCENE, "--out", str(own)], tmp_path, 2, "--overwrite")
    assert (own / "chapter1.tex").read_text() == "precious"


def test_out_empty_string(tmp_path, capsys):
    _check(capsys, ["run", SCENE, "--out", ""], tmp_path, 2, "--out")


def test_out_not_writable(tmp_path, capsys, monkeypatch):
    # as root a read-only mode does not stop writes, so the access check itself is exercised
    monkeypatch.setattr(os, "access", lambda p, mode: False)
    _check(capsys, ["run", SCENE, "--out", str(tmp_path / "o")], tmp_path, 2, "not writable")


def test_out_rule_replaces_own_result_as_a_whole(tmp_path, capsys):
    out = tmp_path / "dir with spaces ünïcode" / "deeper"
    argv = ["run", SCENE, "--out", str(out), "--quiet", "--accuracy", "fast"]
    assert main(argv) == 0
    assert (out / ".jamctl-output").is_file() and (out / "summary.json").is_file()
    (out / "stale_from_another_job.csv").write_text("old")
    write_marker(out, "phase-diagram")  # as if an earlier job of another kind wrote it all
    assert main(argv) == 0  # a directory jamctl wrote is replaced as a whole
    assert not (out / "stale_from_another_job.csv").exists()
    assert oct((out / "summary.json").stat().st_mode & 0o777) == oct(0o666 & ~_umask())
    assert oct(out.stat().st_mode & 0o777) == oct(0o777 & ~_umask())
    assert [p.name for p in out.parent.iterdir()] == ["deeper"]  # no staging debris
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "x.txt").write_text("x")
    assert (
        main(["run", SCENE, "--out", str(foreign), "--quiet", "--accuracy", "fast", "--overwrite"])
        == 0
    )
    assert not (foreign / "x.txt").exists() and (foreign / "summary.json").exists()
    capsys.readouterr()


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def test_negative_rg_parses_as_a_value(capsys):
    assert main(["critical", "--rg", "-0.5,0.6", "--levels", "1.1", "--json"]) == 0
    assert '"rg": -0.5' in capsys.readouterr().out


def test_real_process_one_line_no_traceback(tmp_path):
    scene = tmp_path / "s.toml"
    scene.write_text(sim(t_end="inf"))
    r = subprocess.run(
        [sys.executable, "-m", "jamctl.cli", "run", str(scene), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "loading.t_end" in r.stderr
    assert not (tmp_path / "o").exists()


# ---- interruption ------------------------------------------------------------------------------
@pytest.mark.parametrize("sig, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
@pytest.mark.parametrize("cmd", ["run", "bench"])
def test_interrupt_leaves_previous_out_untouched(tmp_path, sig, status, cmd):
    out = tmp_path / "out"
    first = ["run", SCENE, "--out", str(out), "--quiet", "--accuracy", "fast"]
    assert subprocess.run([sys.executable, "-m", "jamctl.cli", *first]).returncode == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    if cmd == "run":  # a layered run of several seconds
        argv = [
            "run",
            str(PROBLEMS / "layered_disordered_band.toml"),
            "--out",
            str(out),
            "--set",
            "cells=2048",
            "--set",
            "reltol=1e-10",
        ]
    else:
        argv = ["bench", "--quick", "--out", str(out)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "jamctl.cli", *argv],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
    )

    time.sleep(2.5)
    assert proc.poll() is None, "the job finished before the signal: make it longer"
    t0 = time.monotonic()
    proc.send_signal(sig)
    err = proc.communicate(timeout=30)[1]
    assert time.monotonic() - t0 < 1.5  # promptly
    assert proc.returncode == status, err
    assert err.strip().splitlines()[-1] == "jamctl: interrupted"
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # nothing new, no staging


WORKER_TALKS = """
import time
from jamctl import integrators, interrupt
from jamctl.io.progress import log, setup_cli_logging
interrupt.install()
setup_cli_logging(False)
def job():
    print("started", flush=True)
    while True:  # a worker that never reaches a check point, integrates and writes notes
        with integrators.sundials_quiet():  # (sys.stderr redirected, as around IDAS)
            time.sleep(0.002)
        log.info("a note")
interrupt.run_interruptible(job)
"""


def test_an_interrupted_job_ends_on_the_interrupted_line():
    """The signal while the job is inside an integrator call, whose messages are dropped (the
    line went there and was lost), and a job still writing notes after it (a note of a run's
    setup once came after the line): the line is there, once, and last."""
    proc = subprocess.Popen([sys.executable, "-c", WORKER_TALKS], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    assert proc.stdout.readline() == "started\n"
    time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    err = proc.communicate(timeout=30)[1]
    assert proc.returncode == 143
    assert err.splitlines()[-1] == "jamctl: interrupted" and err.count("interrupted") == 1


@pytest.mark.parametrize("name, key", [("protocol_least_work", "cells"),
                                       ("protocol_robust", "alpha"), ("letter_fit", "cells"),
                                       ("fig2_fig3_critical_shear", "alpha")])  # fmt: skip
def test_a_layer_key_on_a_homogeneous_scene_is_refused(name, key):
    """cells or alpha on a protocol, calibrate or critical scene (all the homogeneous cell)
    had no effect and was accepted; a simulate or control scene (a layered plant) takes them."""
    import jamctl

    with pytest.raises(jamctl.SceneError, match=rf"parameters.{key}: has no effect on a kind"):
        jamctl.load_scene(name, {key: 2})
    for name in ("fig4_double_reversal", "control_mismatch"):
        assert jamctl.load_scene(name, {key: 2}).parameters[key] == 2


def test_integer_ranges_are_written_in_full():
    from jamctl.io.validate import Range

    assert Range(0, 2**32 - 1, integer=True).words() == "an integer in [0, 4294967295]"
    assert Range(1e-14, 1e-2).words() == "a finite number in [1e-14, 0.01]"
    assert Range(0, None, lo_open=True).words() == "a finite number > 0"


@pytest.mark.parametrize("direct, const", [("lam", "lambda_k"), ("psi", "psi_c"), ("psi", "psi_k"),
                                           ("eta", "eta_c"), ("eta", "eta_k")])  # fmt: skip
def test_a_factor_given_directly_with_its_constant_is_refused(direct, const, tmp_path, capsys):
    """lam with lambda_k (psi with psi_c or psi_k, eta with eta_c or eta_k): the constant would
    be silently ignored; refused in the scene, by --set and as API keywords."""
    import jamctl

    out = str(tmp_path / "out")
    argv = ["run", SCENE, "--out", out, "--set", f"{direct}=0.5", "--set", f"{const}=0.7"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"parameters.{const}: has no effect with parameters.{direct}" in err
    with pytest.raises(jamctl.InputError, match=f"{const}: has no effect"):
        jamctl.critical_shear(0.6, **{direct: 0.5, const: 0.7})
    assert not (tmp_path / "out").exists()
    assert main(["run", SCENE, "--out", out, "--set", f"{direct}=0.5", "--quiet", "--accuracy",
                 "fast"]) == 0  # alone, the factor is a scene key like any other  # fmt: skip


def test_quiet_sections_ending_out_of_order_give_stderr_back(monkeypatch):
    """Two threads integrating at once (the API from a thread pool): the first to enter a
    quiet section leaves first. stderr is quiet while either is inside and is the caller's
    again when both have left (a plain redirect, restored by each section in turn, left it
    pointing at the second section's buffer)."""
    import io
    import threading

    from jamctl import integrators

    mine = io.StringIO()
    monkeypatch.setattr(sys, "stderr", mine)
    a_in, b_in, a_out = threading.Event(), threading.Event(), threading.Event()

    def a():
        with integrators.sundials_quiet():
            a_in.set()
            b_in.wait(5)
            print("from a", file=sys.stderr)
        a_out.set()

    def b():
        a_in.wait(5)
        with integrators.sundials_quiet():
            b_in.set()
            a_out.wait(5)
            print("from b", file=sys.stderr)  # a has left: still quiet, b is inside

    threads = [threading.Thread(target=f) for f in (a, b)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert a_out.is_set() and not any(t.is_alive() for t in threads)
    assert sys.stderr is mine
    print("after", file=sys.stderr)
    assert mine.getvalue() == "after\n"
