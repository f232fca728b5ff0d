"""Shared helpers: scenes written to temporary files, runs cached per session."""

from __future__ import annotations

import functools
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"


@pytest.fixture
def write_scene(tmp_path):
    def _write(text: str, name: str = "scene.toml") -> Path:
        p = tmp_path / name
        p.write_text(text)
        return p

    return _write


@functools.cache
def run_bundled(name: str, overrides: tuple = ()):
    """Simulate a bundled scene once per test session: (choice, runs)."""
    from jamctl.io.scene import load_scene
    from jamctl.jobs.simulate import simulate_scene

    scene = load_scene(PROBLEMS / f"{name}.toml", list(overrides))
    return simulate_scene(scene, quiet=True)
