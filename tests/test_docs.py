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
