"""jamctl's logger imports ``logging`` only when a message can be seen (jamctl/io/progress.py)."""

import subprocess
import sys
import textwrap

from conftest import PROBLEMS

RUN = textwrap.dedent(
    f"""
    import sys
    {{first}}
    import jamctl
    jamctl.simulate(jamctl.load_scene({str(PROBLEMS / "fig5_no_jam.toml")!r}, accuracy="fast"),
                    quiet=False)
    print("logging" in sys.modules)
    """
)


def _run(first: str) -> subprocess.CompletedProcess:
    r = subprocess.run(
        [sys.executable, "-c", RUN.format(first=first)], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    return r


def test_info_is_dropped_without_importing_logging_when_nothing_configured_it():
    r = _run("")
    assert r.stdout.split() == ["False"]
    assert "model homogeneous" not in r.stderr  # INFO: below logging's default level


def test_info_reaches_a_handler_the_user_configured():
    r = _run("import logging; logging.basicConfig(level=logging.INFO, format='%(message)s')")
    assert r.stdout.split() == ["True"]
    assert "jamctl: fig5_no_jam: model homogeneous" in r.stderr


def test_warnings_import_logging_and_are_shown():
    code = "from jamctl.io.progress import log; log.warning('careful'); import sys; print('ok')"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.split() == ["ok"]
    assert "careful" in r.stderr  # logging's last-resort handler
