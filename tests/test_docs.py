"""The documentation: the site builds offline with warnings as errors, executing the gallery's
notebooks (each shows a figure); the generated references list every scene key and command;
the README is a front page with the Quick start unchanged; no lab-notebook words; LICENSE,
CHANGELOG and CITATION present and valid."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from dataclasses import fields
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
QUICK_START = (
    "pip install . && jamctl run problems/fig4_double_reversal.toml --out out/fig4\n"
    'pip install -e ".[test]" && python -m pytest\n'
)
LAB_WORDS = re.compile(r"this VM|\bsession|commit [0-9a-f]{7}|issue [0-9]+|measured here", re.I)


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    pytest.importorskip("sphinx")
    pytest.importorskip("myst_nb")
    out = tmp_path_factory.mktemp("html")
    # -j 2: the notebooks execute two at a time (the build took 125 s serial, 76 s so on 2
    # cores, pages identical)
    r = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-j", "2",
                        "-b", "html", str(ROOT / "docs"), str(out)], capture_output=True,
                       text=True, cwd=ROOT)  # fmt: skip
    assert r.returncode == 0, r.stderr[-4000:]
    return out


def test_the_site_builds_with_warnings_as_errors_and_the_gallery_shows_figures(site):
    pages = sorted((site / "gallery").glob("0*.html"))
    assert len(pages) == len(list((ROOT / "notebooks").glob("*.ipynb"))) >= 6
    for page in pages:
        html = page.read_text()
        assert "<img" in html and ("data:image/png" in html or "_images/" in html), page.name
        assert "Traceback" not in html, page.name


def test_generated_references_cover_every_key_and_command(site):
    from jamctl.cli import _parser
    from jamctl.io.control_settings import ControlSettings, EstimatorSettings
    from jamctl.io.settings import InitialState, Parameters, ProtocolSettings, SolverSettings

    keys = (site / "reference" / "scenes.html").read_text()
    for cls in (Parameters, SolverSettings, InitialState, ProtocolSettings, ControlSettings,
                EstimatorSettings):  # fmt: skip
        for f in fields(cls):
            assert f"<code class=\"docutils literal notranslate\"><span class=\"pre\">{f.name}" \
                in keys, (cls.TABLE, f.name)  # fmt: skip
    cli = (site / "reference" / "cli.html").read_text()
    for name in _parser()._subparsers._group_actions[0].choices:
        assert f"jamctl {name}" in cli, name
    assert "jamctl" in (site / "reference" / "api.html").read_text()


def test_every_python_example_of_the_user_guide_runs(tmp_path, monkeypatch, capsys):
    """Each guide page's Python blocks, in order, as written, from a folder with the bundled
    scenes; where a page's example reads what its shell command wrote (an export), that folder
    comes from the API first (the homogeneous Fig. 4 scene: the same functions as the page's
    64-cell scene, 6x faster to export). The README's example has its own test (test_api)."""
    import jamctl

    shutil.copytree(ROOT / "problems", tmp_path / "problems")
    monkeypatch.chdir(tmp_path)
    ran = []
    for page in sorted((ROOT / "docs" / "guide").glob("*.md")):
        blocks = re.findall(r"```python\n(.*?)```", page.read_text(), re.S)
        if "out/export/" in "".join(blocks):
            jamctl.export("fig4_double_reversal", tmp_path / "out" / "export")
        for i, code in enumerate(blocks):
            exec(compile(code, f"{page.name}, example {i + 1}", "exec"), {})
            ran.append(page.name)
    jamctl.show_progress(False)
    assert {"calibrate.md", "export.md", "python.md"} <= set(ran)
    out = capsys.readouterr().out
    assert "ok" in out and "DM(" in out  # the fit's status and the exported function's value


def test_readme_is_a_front_page_with_the_quick_start_unchanged():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 250
    assert QUICK_START in text and "## Quick start" in text
    run = (ROOT / ".ci" / "run").read_text()
    assert 'pip install -e ".[test]" && python -m pytest' in run


def test_user_docs_speak_of_the_product_not_of_the_work():
    files = [ROOT / "README.md", *(ROOT / "docs").rglob("*.md")]
    hits = [(f.name, m.group()) for f in files if "_build" not in f.parts
            for m in LAB_WORDS.finditer(f.read_text())]  # fmt: skip
    assert not hits, hits


def test_license_changelog_and_citation():
    assert "MIT License" in (ROOT / "LICENSE").read_text()
    log = (ROOT / "CHANGELOG.md").read_text()
    from jamctl import __version__

    for v in ("0.1.0", "0.2.0", __version__):
        assert f"## [{v}]" in log, v
    assert "Keep a Changelog" in log
    cff = ROOT / "CITATION.cff"
    assert f"version: {__version__}" in cff.read_text() and "Amereh" in cff.read_text()
    pytest.importorskip("cffconvert")
    exe = shutil.which("cffconvert") or str(Path(sys.executable).with_name("cffconvert"))
    r = subprocess.run([exe, "--validate", "-i", str(cff)], capture_output=True, text=True)
    assert r.returncode == 0 and "are valid" in r.stdout, r.stdout + r.stderr


def _shell_examples() -> list[tuple[str, list[str]]]:
    """``(page, argv)`` of every ``jamctl`` line in the README's and the docs' shell blocks,
    comments dropped, in page order."""
    import shlex

    out = []
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]:
        if {"_build", "_generated", "out"} & set(page.parts):
            continue
        for block in re.findall(r"```(?:bash|console|sh|shell)\n(.*?)```", page.read_text(), re.S):
            for line in block.splitlines():
                line = line.split("#")[0].strip()
                if "jamctl " in line and "[" not in line:  # "[--executor ...]": a usage line
                    out.append((page.name, shlex.split(line[line.index("jamctl ") :])[1:]))
    return out


def test_every_documented_command_line_parses_and_names_a_scene_that_exists():
    """Each ``jamctl`` line the docs show is a valid command line of today's CLI (its flags and
    choices), and a scene it names is a bundled scene or a repository file."""
    from jamctl.cli import _parser
    from jamctl.io.scene import resolve

    lines = _shell_examples()
    assert len(lines) >= 25
    commands = set()
    for page, argv in lines:
        try:
            args = _parser().parse_args(argv)
        except SystemExit:
            pytest.fail(f"{page}: jamctl {' '.join(argv)} does not parse")
        commands.add(argv[0])
        scene = getattr(args, "scene", None)
        if isinstance(scene, str) and argv[0] != "scenes":
            path = resolve(scene)
            assert path.is_file() or (ROOT / path).is_file(), (page, scene)
    assert {"run", "critical", "phase-diagram", "calibrate", "protocol", "control",
            "export"} <= commands  # fmt: skip


@pytest.mark.slow
def test_every_documented_command_line_runs(tmp_path):
    """The docs' ``jamctl`` lines as written, from a folder holding the bundled scenes
    (``problems/``): each exits 0. A line that reads what another writes (the phase diagram's
    ``--uncertainty out/fit/calibration.json``) is retried after the others (about 4 minutes)."""
    shutil.copytree(ROOT / "problems", tmp_path / "problems")
    todo = list(dict.fromkeys(tuple(argv) for _, argv in _shell_examples()))
    failed: dict = {}
    for _ in range(2):
        for argv in todo:
            quiet = ["--quiet"] if "--out" in argv else []
            r = subprocess.run([sys.executable, "-m", "jamctl", *argv, *quiet],
                               capture_output=True, text=True, cwd=tmp_path)  # fmt: skip
            if r.returncode:
                failed[argv] = r.stderr[-2000:]
            else:
                failed.pop(argv, None)
        todo = list(failed)
    assert not failed, failed
