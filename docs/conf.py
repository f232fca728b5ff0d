"""Sphinx configuration of jamctl's documentation (MyST Markdown, notebooks by myst-nb)."""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "_ext"))

import jamctl  # noqa: E402

project = "jamctl"
author = "the jamctl developers"
copyright = "2026, the jamctl developers"
release = version = jamctl.__version__

extensions = [
    "myst_nb",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "jamctl_reference",
]
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3
source_suffix = {".md": "myst-nb", ".ipynb": "myst-nb"}
# generated or included pages are read through their including page only
exclude_patterns = ["_build", "**.ipynb_checkpoints", "**/_generated/*", "_*.md", "**/out/**"]
html_theme = "furo"
html_title = f"jamctl {release}"
autodoc_member_order = "bysource"
autodoc_typehints = "description"
napoleon_numpy_docstring = True
# The gallery: the notebooks are executed at build time (their stored copies have no outputs).
nb_execution_mode = "force"
nb_execution_timeout = 300
nb_execution_raise_on_error = True
# each executed page runs in a temporary directory: the files it writes (out/...) never land in
# the source tree
nb_execution_in_temp = True
nb_execution_show_tb = True
suppress_warnings = ["mystnb.unknown_mime_type"]
