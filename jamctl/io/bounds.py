"""Work bounds: estimate a job's size before it starts and refuse what cannot finish in reasonable
time or memory on a 2-core, 24 GiB machine, naming the estimate and the key to change.
``force=True`` (``--force``) lets an expert go on.

The time model is deliberately conservative (the band scene, 64 cells to t_hat = 1100 at
output_dt = 2, took ~0.05 s on a 2-core machine; the model says ~0.2 s): a bound, not a forecast.
"""

from __future__ import annotations

from jamctl.errors import InputError

MAX_SECONDS = 1800.0  #: refuse a job estimated to take longer than this (30 min)
MAX_BYTES = 8 * 2**30  #: ... or to hold more recorded results than this in memory (8 GiB)
MAX_OUTPUTS = 2_000_000  #: ... or to record more output points per case than this
MAX_CELLS = 4096  #: finer grids than this are refused (grid error at 1024 cells is ~1e-7)
SECONDS_PER_CELL_POINT = 2e-6  #: cost model: (outputs + t_hat span) x cells x this ...
SECONDS_PER_CELL_SETUP = 4e-3  #: ... + cells x this (symbolic set-up; measured 2.5e-5 s per
#: cell and output at 1e5 cells, where the set-up and the sparse factorisation dominate)


def _refuse(where: str, what: str, keys: str) -> InputError:
    return InputError(
        f"{where}: work bound: {what}; change {keys}, or pass --force (API: "
        "force=True) to run it anyway"
    )


def simulation(scene, cells: int, unknowns_per_cell: int, force: bool = False) -> dict:
    """Estimate (and bound) every case of a simulate scene: output points, memory, time."""
    dt = scene.solver["output_dt"]
    grid(scene, cells, force)
    worst = {"outputs": 0.0, "bytes": 0.0, "seconds": 0.0}
    for case in scene.cases:
        span = case.schedule.t_end - min(0.0, case.schedule.points[0][0])
        outputs = span / dt + 2 * len(case.schedule.points) + 2
        values = outputs * cells * (unknowns_per_cell + 3)
        est = {
            "outputs": outputs,
            "bytes": 8.0 * 4 * values,
            "seconds": (outputs + span) * cells * SECONDS_PER_CELL_POINT,
        }
        worst = {k: max(worst[k], est[k]) for k in worst}
        if force:
            continue
        where = str(scene.path)
        if outputs > MAX_OUTPUTS:
            raise _refuse(
                where,
                f"case {case.label} would record {outputs:.3g} output points "
                f"(t_hat span {span:.3g} / output_dt {dt:.3g}; at most "
                f"{MAX_OUTPUTS:.0e})",
                "loading.t_end or solver.output_dt",
            )
        if est["bytes"] > MAX_BYTES:
            raise _refuse(
                where,
                f"case {case.label} would hold ~{est['bytes'] / 2**30:.3g} GiB "
                f"of results ({outputs:.3g} points x {cells} cells; at most "
                f"{MAX_BYTES / 2**30:.0f} GiB)",
                "parameters.cells, solver.output_dt or loading.t_end",
            )
        if est["seconds"] > MAX_SECONDS:
            raise _refuse(
                where,
                f"case {case.label} is estimated at ~{est['seconds']:.3g} s "
                f"({cells} cells over t_hat span {span:.3g}; at most "
                f"{MAX_SECONDS:.0f} s)",
                "parameters.cells or loading.t_end",
            )
    return worst


def grid(scene, n: int, force: bool = False) -> None:
    """Refuse a layered grid finer than :data:`MAX_CELLS` (unless ``force``)."""
    if n > MAX_CELLS and not force:
        raise _refuse(
            str(scene.path),
            f"{n} cells (at most {MAX_CELLS}: the grid error is "
            f"second order, ~1e-7 at 1024 cells; ~{n * SECONDS_PER_CELL_SETUP:.3g} s "
            "of set-up alone)",
            "parameters.cells",
        )


def count(where: str, what: str, n: float, limit: float, keys: str, force: bool = False) -> None:
    """Bound a number of solves/repeats (sweeps, benchmarks)."""
    if not force and n > limit:
        raise _refuse(where, f"{what} = {n:.3g} (at most {limit:.3g})", keys)


def phase_solves(
    points: int, level_points: int, gamma0_points: int, where: str, keys: str, force: bool = False
) -> None:
    """Bound a phase diagram's solves (points x level points + points x pre-shear points)."""
    solves = points * max(level_points, 1) + points * max(gamma0_points, 1)
    count(
        where, "solves (points x level-points + points x gamma0-points)", solves, 1e5, keys, force
    )
