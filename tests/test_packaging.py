"""Every Python package of jamctl is listed in pyproject.toml (a non-editable ``pip install .``,
the Quick start's first command, installs only the listed ones)."""

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_package_is_installed():
    listed = set(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    found = {
        ".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "jamctl").rglob("__init__.py")
    }
    assert found == listed, (found - listed, listed - found)
