"""Every notebook uses only the public API and is stored without outputs. That each runs top to
bottom and shows its figures inline is checked where they are executed: the documentation build
(tests/test_docs.py, the gallery)."""

import re
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


def test_there_are_notebooks():
    assert len(NOTEBOOKS) >= 6


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_stored_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, path.name


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_uses_only_the_public_api(path):
    nb = nbformat.read(path, as_version=4)
    code = "\n".join(c.source for c in nb.cells if c.cell_type == "code")
    assert "import jamctl" in code
    assert "from jamctl" not in code and "jamctl._" not in code, path.name
    assert 'matplotlib.use("Agg")' not in code and "savefig" not in code, path.name
    used = set(re.findall(r"jamctl\.([A-Za-z_]+)", code))
    import jamctl

    assert used <= set(jamctl.__all__) | {"cli"}, used - set(jamctl.__all__)
