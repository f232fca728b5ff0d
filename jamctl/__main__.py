"""``python -m jamctl``: the ``jamctl`` command."""

from jamctl.cli import run

run()
