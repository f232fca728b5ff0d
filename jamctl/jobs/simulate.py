"""``jamctl run``: the pipeline scene -> model -> reduction -> solver -> result files.

The result object (:func:`jamctl.api.simulate`) writes the files; this module runs the cases and
reports progress (a line on a terminal only: nothing is written to logs or pipes).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from jamctl.discretise import reduction
from jamctl.io.progress import ProgressLine, log
from jamctl.io.scene import Scene
from jamctl.solvers import summary as results
from jamctl.solvers.simulate import run_timed

SUMMARY_KEYS = (
    "rg",
    "mu_s",
    "mu_1",
    "beta",
    "H_over_d",
    "alpha",
    "normal_stress_coupling",
    "cells",
    # Eq. (5), opened
    "lambda_k",
    "psi_c",
    "psi_k",
    "eta_c",
    "eta_k",
    "lam",
    "psi",
    "eta",
    "rate_magnitude",
)


class Progress:
    """Progress of one case in t_hat: a terminal-only line (see :mod:`jamctl.io.progress`) and an
    optional ``callback(label, t_hat)``."""

    def __init__(
        self,
        label: str,
        t_end: float,
        quiet: bool = False,
        callback: Callable[[str, float], None] | None = None,
    ):
        self.label, self.callback = label, callback
        self.line = ProgressLine(t_end, f"case {label}: t_hat", quiet, delay=2.0)

    def __call__(self, t: float) -> None:
        if self.callback is not None:
            self.callback(self.label, t)
        self.line.set(t)

    def done(self) -> None:
        self.line.close()


def simulate_scene(
    scene: Scene,
    force_model=None,
    force_orientation=None,
    quiet=False,
    progress: Callable[[str, float], None] | None = None,
    force: bool = False,
):
    """Run every case of a simulate scene; returns ``(choice, [(case, setup, traj, derived,
    summary)])``. The work is bounded first (:mod:`jamctl.io.bounds`; ``force`` skips that)."""
    from jamctl.io import bounds
    from jamctl.model import equations

    want = force_model or scene.solver["model"]
    if want == "layered" or (want == "auto" and not reduction.is_uniform(scene)):
        bounds.grid(scene, scene.parameters["cells"], force)  # before any per-cell work
    choice = reduction.choose(scene, force_model, force_orientation)
    cells = 1 if choice.model == "homogeneous" else scene.parameters["cells"]
    bounds.simulation(scene, cells, equations.state_size(choice.orientation), force)
    if not quiet:
        log.info(
            f"jamctl: {scene.name}: model {choice.model} ({choice.orientation}): {choice.reason}"
        )
    out = []
    for case in scene.cases:
        setup = reduction.build_setup(scene, choice, case.schedule.pre)
        prog = Progress(case.label, case.schedule.t_end, quiet, progress)
        tr, wall = run_timed(setup, case.schedule, prog)
        prog.done()
        d = results.derived(setup, tr, case.schedule)
        summ = results.case_summary(setup, tr, case.schedule, d, case.label, wall)
        out.append((case, setup, tr, d, summ))
    return choice, out


def steady_info(scene: Scene, pre: float) -> dict:
    """The pre-reversal steady state (Newton) with its stability eigenvalues (per unit strain)."""
    from jamctl.model import strain

    s = float(np.sign(pre))
    a, _ = reduction.reference_state(scene, s)
    eig = strain.stability(a, scene.parameters["rg"], s)
    return {
        "A_xx_A_yy_A_xy": a.tolist(),
        "direction": s,
        "eigenvalues": [[float(e.real), float(e.imag)] for e in eig],
        "stable": bool(np.all(eig.real < 0)),
    }
