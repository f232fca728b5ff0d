"""Result directories: nothing lost, nothing mixed (jamctl/io/output.py, load_result)."""

from __future__ import annotations

import shutil

import pytest
from conftest import PROBLEMS

import jamctl
from jamctl.errors import InputError
from jamctl.io.output import MARKER, staged_output


def test_a_foreign_directory_appearing_during_the_run_is_never_replaced(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(InputError, match="appeared or changed during the run"):
        with staged_output(out) as stage:
            (stage / "summary.json").write_text("{}")
            out.mkdir()  # the user's thesis lands there meanwhile
            (out / "thesis.tex").write_text("chapter 1")
    assert (out / "thesis.tex").read_text() == "chapter 1"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no staging debris
    # the same for a file dropped into a target that was empty at the start
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="appeared or changed"):
        with staged_output(empty):
            (empty / "notes.txt").write_text("mine")
    assert (empty / "notes.txt").read_text() == "mine"


def test_overwrite_replaces_only_what_was_checked(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("to be replaced")
    with staged_output(out, overwrite=True) as stage:
        (stage / "a.txt").write_text("new")
    assert (out / "a.txt").is_file() and not (out / "old.txt").exists()
    with pytest.raises(InputError, match="appeared or changed"):
        with staged_output(out, overwrite=True):
            shutil.rmtree(out)
            out.mkdir()  # swapped for another directory during the run
            (out / "other.txt").write_text("someone else's")
    assert (out / "other.txt").is_file()


def test_out_as_a_link_writes_into_its_target_and_keeps_the_link(tmp_path):
    target = tmp_path / "real"
    target.mkdir()
    link = tmp_path / "link"
    link.symlink_to(target)
    res = jamctl.simulate(jamctl.load_scene(PROBLEMS / "fig4_double_reversal.toml",
                                            accuracy="fast"))  # fmt: skip
    res.save(link)
    assert link.is_symlink() and (target / "summary.json").is_file()
    assert (target / MARKER).is_file()
    res.save(link)  # again: jamctl's own result behind the link is replaced
    assert link.is_symlink()


def test_a_reader_never_mixes_files_of_two_runs(tmp_path):
    a = jamctl.simulate(jamctl.load_scene(PROBLEMS / "fig4_double_reversal.toml",
                                          accuracy="fast"))  # fmt: skip
    b = jamctl.simulate(jamctl.load_scene(PROBLEMS / "fig4_double_reversal.toml",
                                          accuracy="fast", rg=0.5))  # fmt: skip
    a.save(tmp_path / "a")
    b.save(tmp_path / "b")
    assert jamctl.load_result(tmp_path / "a").summary["parameters"]["rg"] == 0.6
    shutil.copy(tmp_path / "b" / "timeseries.csv", tmp_path / "a" / "timeseries.csv")
    with pytest.raises(InputError, match="do not match the marker"):
        jamctl.load_result(tmp_path / "a")
    # without a marker (a result from an older jamctl, or copied by hand) the files are read as
    # they are, but a NaN, which jamctl never writes, is refused (it was loaded as t_jam = nan)
    (tmp_path / "b" / MARKER).unlink()
    text = (tmp_path / "b" / "summary.json").read_text()
    (tmp_path / "b" / "summary.json").write_text(
        text.replace('"t_jam": ', '"t_jam": NaN, "x": ', 1)
    )
    with pytest.raises(InputError, match="jamctl writes no NaN"):
        jamctl.load_result(tmp_path / "b")


@pytest.mark.parametrize("bad", ["no", 1, None])
def test_save_keywords_are_type_checked_and_speak_api(tmp_path, bad):
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "keep.txt").write_text("mine")
    res = jamctl.simulate(jamctl.load_scene(PROBLEMS / "fig4_double_reversal.toml",
                                            accuracy="fast"))  # fmt: skip
    with pytest.raises(InputError, match=r"^save: overwrite: .* allowed: True or False"):
        res.save(foreign, overwrite=bad)
    assert (foreign / "keep.txt").read_text() == "mine"
    with pytest.raises(InputError, match=r"^save: out: .*non-empty directory"):
        res.save(foreign)


def test_a_csv_whose_rows_and_columns_disagree_is_refused(tmp_path):
    from jamctl.io.output import write_csv

    with pytest.raises(ValueError, match="a row of 3 fields under 2 columns"):
        write_csv(tmp_path / "t.csv", ["a", "b"], [[1, 2], [1, 2, 3]])


def test_a_location_where_no_folder_can_be_made_is_refused_before_the_run(tmp_path, monkeypatch):
    """Permission bits can say yes where no folder can be created (/proc, a read-only mount, a
    full disk): ``--out`` there is one line, exit 2, before any solve (under /proc it was an
    internal error, exit 70, after the run); nothing is left behind."""
    import os
    import subprocess
    import sys
    import tempfile

    if os.path.isdir("/proc/self") and os.access("/proc", os.W_OK):
        cmd = [sys.executable, "-m", "jamctl", "run", "fig4_double_reversal"]
        r = subprocess.run([*cmd, "--out", "/proc/jamctl-out"], capture_output=True, text=True)
        err = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(err) == 1, err
        assert "--out: /proc/jamctl-out: a folder cannot be created in /proc" in err[0]

    def no_room(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(tempfile, "mkdtemp", no_room)
    with pytest.raises(InputError, match=r"\(No space left on device\); allowed: a writable"):
        with staged_output(tmp_path / "new" / "out"):
            pass
    assert not (tmp_path / "new").exists()


def _run(scene, out, *flags):
    from jamctl.cli import main

    return main(["run", str(scene), "--out", str(out), "--quiet", "--accuracy", "fast", *flags])


def test_out_never_replaces_the_working_directory_home_or_an_input(tmp_path, monkeypatch,
                                                                  capsys):  # fmt: skip
    work = tmp_path / "work"
    (work / "sub").mkdir(parents=True)
    scene = work / "sub" / "scene.toml"
    shutil.copy(PROBLEMS / "fig4_double_reversal.toml", scene)
    (work / "notes.txt").write_text("mine")
    monkeypatch.chdir(work / "sub")
    monkeypatch.setenv("HOME", str(tmp_path))
    for out, why in ((".", "holds the current directory"), ("..", "holds the current directory"),
                     ("not_there/..", "holds the current directory"),
                     (tmp_path, "is the home directory"), (work / "sub", "holds the current"),
                     ("/", "is the file system root")):  # fmt: skip
        assert _run("scene.toml", out, "--overwrite") == 2
        assert why in capsys.readouterr().err
    monkeypatch.chdir(tmp_path / "..")
    assert _run(scene, work / "sub", "--overwrite") == 2  # the scene is in it
    err = capsys.readouterr().err
    assert "holds the input file" in err and "scene.toml" in err
    assert scene.is_file() and (work / "notes.txt").read_text() == "mine"
    # a path through ".." is replaced as the directory it names (no internal error)
    (tmp_path / "res" / "deeper").mkdir(parents=True)
    assert _run(scene, tmp_path / "res" / "deeper" / "..", "--overwrite") == 0
    assert (tmp_path / "res" / "summary.json").is_file()
    assert not (tmp_path / "res" / "deeper").exists()


def test_a_file_added_to_a_result_is_not_deleted_without_overwrite(tmp_path, capsys):
    out = tmp_path / "out"
    scene = PROBLEMS / "fig4_double_reversal.toml"
    assert _run(scene, out) == 0
    assert _run(scene, out) == 0  # jamctl's own result: replaced
    (out / "my_notes.txt").write_text("keep me")
    assert _run(scene, out) == 2
    assert "holds my_notes.txt, which jamctl did not write" in capsys.readouterr().err
    assert (out / "my_notes.txt").read_text() == "keep me"
    assert _run(scene, out, "--overwrite") == 0
    assert not (out / "my_notes.txt").exists() and (out / "summary.json").is_file()
    (out / MARKER).write_text('{"written_by": "simulate"}\n')  # a marker that lists no files
    assert _run(scene, out) == 2
    assert "does not list the files of the run" in capsys.readouterr().err


def test_out_names_that_cannot_be_made_are_refused_before_the_run(tmp_path, capsys):
    """A name too long, a dangling link, a loop of links (as --out or on its way): each was an
    internal error or a whole run ending in a misleading "changed during the run"."""
    scene = PROBLEMS / "fig4_double_reversal.toml"
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    (tmp_path / "loop_a").symlink_to(tmp_path / "loop_b")
    (tmp_path / "loop_b").symlink_to(tmp_path / "loop_a")
    for out, says in ((tmp_path / ("x" * 300), "File name too long"),
                      (tmp_path / "new" / ("x" * 300) / "x", "File name too long"),
                      (tmp_path / "dangling", "is a symbolic link to"),
                      (tmp_path / "loop_a", "does not exist or loops"),
                      (tmp_path / "loop_a" / "sub", "loop_a is a symbolic link"),
                      (tmp_path / "dangling" / "sub", "dangling is a symbolic link")):  # fmt: skip
        assert _run(scene, out) == 2
        err = capsys.readouterr().err
        assert says in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "nowhere").exists() and not (tmp_path / "new").exists()


def test_every_saved_job_reads_back_as_its_result_class(tmp_path):
    """load_result reads any directory jamctl wrote: each job's result class, its JSON as
    ``data``, every file byte for byte; a file changed since is refused."""
    import json

    jobs = {
        "phase_diagram": (jamctl.phase_diagram(points=3, level_points=2, gamma0_points=1),
                          "PhaseDiagram", "phase_diagram.json"),
        "calibrate": (jamctl.calibrate("letter_fit"), "CalibrationResult", "calibration.json"),
        "export": (jamctl.export("fig5_no_jam", formats="casadi"), "ExportResult",
                   "manifest.json"),
        "critical": (jamctl.run_scene("fig2_fig3_critical_shear"), "JobResult", "summary.json"),
    }  # fmt: skip
    for kind, (res, cls, main) in jobs.items():
        res.save(tmp_path / kind)
        back = jamctl.load_result(tmp_path / kind)
        assert type(back).__name__ == cls and back.kind == kind
        assert back.files == res.files
        assert back.data == json.loads(res.files[main])
    fit = jamctl.load_result(tmp_path / "calibrate")
    assert fit.values == jobs["calibrate"][0].values and fit.plot("fit") is not None
    assert jamctl.load_result(tmp_path / "phase_diagram").rg.tolist() == \
        jobs["phase_diagram"][0].rg.tolist()  # fmt: skip
    f = jamctl.load_result(tmp_path / "export").function("tau_cr")
    assert f.name() == "tau_cr"
    (tmp_path / "calibrate" / "residuals.csv").write_text("set\nx\n")
    with pytest.raises(InputError, match="do not match the marker"):
        jamctl.load_result(tmp_path / "calibrate")
    (tmp_path / "phase_diagram" / "phase_map.csv").unlink()
    with pytest.raises(InputError, match="do not match the marker"):  # a file missing
        jamctl.load_result(tmp_path / "phase_diagram")


def test_a_benchmark_directory_reads_back(tmp_path):
    """jamctl bench wrote directories load_result refused ("summary.json: not found ... a
    directory jamctl wrote"): the work-precision study comes back as its WorkPrecisionResult,
    any other benchmark as a JobResult of its one JSON file."""
    import json
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "jamctl", "bench", "critical", "--shapes", "2",
                        "--repeats", "1", "--out", str(tmp_path / "b"), "--quiet"],
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr
    back = jamctl.load_result(tmp_path / "b")
    assert type(back).__name__ == "JobResult" and back.kind == "bench"
    assert back.data == json.loads((tmp_path / "b" / "bench_critical.json").read_text())
    from jamctl.results import WorkPrecisionResult

    study = {"ratios_at_equal_error": {"x": 2.0}}  # a saved study's shape, not a run of it
    csv = b"study,method,knob,quantity,value,error,time_s\na,idas,1e-8,gamma,1.0,1e-9,0.1\n"
    WorkPrecisionResult(kind="bench", data=study, files={
        "summary.json": json.dumps(study).encode(), "work_precision.csv": csv,
    }).save(tmp_path / "w")  # fmt: skip
    back = jamctl.load_result(tmp_path / "w")
    assert type(back) is WorkPrecisionResult and back.ratios_at_equal_error == {"x": 2.0}
    assert back.runs["value"].tolist() == [1.0]


def test_a_fifo_in_a_result_directory_is_refused_not_read(tmp_path):
    """load_result opened every file to read it: a FIFO in place of timeseries.csv (or of the
    marker) blocked the reader forever. It is refused in one line (a FIFO marker is no marker)."""
    import os
    import subprocess
    import sys

    res = jamctl.simulate(jamctl.load_scene(PROBLEMS / "fig5_no_jam.toml", accuracy="fast",
                                            overrides={"loading.t_end": 50.0}))  # fmt: skip
    res.save(tmp_path / "a")
    (tmp_path / "a" / "timeseries.csv").unlink()
    os.mkfifo(tmp_path / "a" / "timeseries.csv")
    res.save(tmp_path / "b")
    (tmp_path / "b" / MARKER).unlink()
    os.mkfifo(tmp_path / "b" / MARKER)
    code = ("import sys, jamctl\ntry:\n    jamctl.load_result(sys.argv[1])\nexcept "
            "jamctl.InputError as e:\n    print(e)\nelse:\n    print('loaded')\n")  # fmt: skip
    out = [subprocess.run([sys.executable, "-c", code, str(tmp_path / d)], capture_output=True,
                          text=True, timeout=120).stdout.strip() for d in "ab"]  # fmt: skip
    assert out[0].endswith("timeseries.csv: file: not a regular file; allowed: the files jamctl "
                           "wrote"), out  # fmt: skip
    assert out[1] == "loaded"
    # --out a directory whose marker is a FIFO: the check of who wrote it blocked too
    (tmp_path / "c").mkdir()
    os.mkfifo(tmp_path / "c" / MARKER)
    r = subprocess.run([sys.executable, "-m", "jamctl", "run", str(PROBLEMS / "fig5_no_jam.toml"),
                        "--out", str(tmp_path / "c"), "--accuracy", "fast"],
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert r.returncode == 2 and "is a non-empty directory that jamctl did not write" in r.stderr


def _alter(folder, name, change) -> None:
    """Change the file ``name`` of a result directory and rewrite the marker's digest to match
    (as a user who edits both would)."""
    import json

    from jamctl.digest import sha512

    path = folder / name
    path.write_text(change(path.read_text()))
    marker = json.loads((folder / MARKER).read_text())
    marker["sha512"][name] = sha512(path.read_bytes()).hexdigest()
    (folder / MARKER).write_text(json.dumps(marker))


def test_a_result_altered_with_its_marker_is_an_input_error_naming_the_directory(tmp_path):
    """The marker's digests can be rewritten: content that is not what jamctl writes (a key
    removed, text for a number, a table's column gone) is then an InputError naming the
    directory, at load or when the figure is drawn, never a KeyError or TypeError from inside;
    a wrong argument stays the caller's TypeError, and a result computed in the process is not
    guarded (an error there is jamctl's own)."""
    import json
    import re

    sim = jamctl.simulate(jamctl.load_scene(PROBLEMS / "fig5_no_jam.toml", accuracy="fast",
                                            overrides={"loading.t_end": 50.0}))  # fmt: skip
    pd = jamctl.phase_diagram(points=3, level_points=2, gamma0_points=1)

    def at(name):  # a path of tmp_path as a regular expression matches it
        return re.escape(str(tmp_path / name))

    def without(*keys):  # the JSON text without the entry at ``keys``
        def change(text):
            obj = json.loads(text)
            inner = obj
            for k in keys[:-1]:
                inner = inner[k]
            del inner[keys[-1]]
            return json.dumps(obj)

        return change

    sim.save(tmp_path / "a")  # a case's summary without "jammed": refused at load
    _alter(tmp_path / "a", "summary.json", without("cases", 0, "jammed"))
    with pytest.raises(InputError, match=rf"^{at('a')}: jammed: missing; allowed: the "
                                         r"files as jamctl wrote them \(unaltered\)$"):  # fmt: skip
        jamctl.load_result(tmp_path / "a")

    sim.save(tmp_path / "b")  # text for r_g: loads, but its figure cannot be titled
    _alter(tmp_path / "b", "summary.json",
           lambda t: json.dumps({**json.loads(t), "parameters": {"rg": "x"}}))  # fmt: skip
    back = jamctl.load_result(tmp_path / "b")
    with pytest.raises(InputError, match=rf"^{at('b')}: .*allowed: the files as jamctl"):
        back.plot()
    with pytest.raises(TypeError):  # the caller's mistake, not the file's
        back.plot(nme="rate_strain.png")

    pd.save(tmp_path / "c")  # the phase boundary's table cut to its header: refused at load
    _alter(tmp_path / "c", "phase_boundary.csv", lambda t: t.splitlines()[0] + "\n")
    with pytest.raises(InputError, match=rf"^{at('c')}: "):
        jamctl.load_result(tmp_path / "c")
    pd.save(tmp_path / "d")  # the map's gamma_cr column gone: named
    _alter(tmp_path / "d", "phase_map.csv",
           lambda t: "".join(r.rsplit(",", 1)[0] + "\n" for r in t.splitlines()))  # fmt: skip
    with pytest.raises(InputError, match=rf"^{at('d')}: gamma_cr: missing"):
        jamctl.load_result(tmp_path / "d")

    ex = jamctl.export("fig5_no_jam", formats="casadi")  # a function, a figure not as written
    ex.save(tmp_path / "e")
    for name in ("tau_cr.casadi", "dae_jacobian_sparsity.png"):
        (tmp_path / "e" / name).write_bytes(b"garbage")
        _alter(tmp_path / "e", name, lambda t: t)
    back = jamctl.load_result(tmp_path / "e")
    with pytest.raises(InputError, match=rf"^{at('e/tau_cr.casadi')}: not a CasADi"):
        back.function("tau_cr")
    with pytest.raises(InputError, match=rf"^{at('e/dae_jacobian_sparsity.png')}: not a"):
        back.plot()

    sim.summary["parameters"]["rg"] = "x"  # computed here: jamctl's own error, unconverted
    with pytest.raises(ValueError) as err:
        sim.plot()
    assert not isinstance(err.value, InputError)
