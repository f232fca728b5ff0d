"""Time to answer: what a user waits for, whole process (imports and set-up included), each
jamctl command beside the fastest plain SciPy script of the same physics, run alternately in
fresh processes; medians of ``repeats`` pairs. Accuracy is measured against an independent
reference (the SciPy script at a tight tolerance); for the layered problems the peer is timed at
the loosest of its tolerances that is at least as accurate as jamctl, so each ratio is at equal
or better accuracy for the peer.

Every command runs once untimed first, and the child processes may write bytecode even where the
caller sets ``PYTHONDONTWRITEBYTECODE=1`` (a user's installation has compiled ``.pyc`` files), so
both sides are timed as a user runs them, not with their Python sources compiled afresh each time.

Each ratio is given twice: the ratio of the two medians, and the quartiles of the per-pair ratios
(``ratio_pair_quartiles``; each pair ran back to back, so a drift of the machine's speed cancels).

``jamctl bench time-to-answer --out DIR`` writes ``time_to_answer.json``.
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from jamctl.io.progress import log
from jamctl.io.scene import BUNDLED

PY = sys.executable
#: The standalone peer scripts (NumPy and SciPy only): run as files, they never import jamctl.
SCRIPTS = Path(__file__).parent / "scripts"


def _peer(name: str, *args) -> list[str]:
    return [PY, str(SCRIPTS / f"{name}.py"), *args]


#: The child processes' environment: as the caller's, but allowed to cache bytecode.
ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
#: DOP853 tolerances tried for the peer of the layered problems (loosest first).
PEER_RTOLS = ("1e-3", "3e-4", "1e-4", "3e-5", "1e-5", "3e-6", "1e-6", "1e-7", "1e-8")


def _timed(cmd: list[str], env: dict | None = None) -> tuple[float, str]:
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=ENV if env is None else env)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        from jamctl.errors import SolverError

        tail = " ".join(r.stderr.split())[-300:]
        raise SolverError(f"bench: {' '.join(cmd[:4])} ... exited {r.returncode}: {tail}")
    return wall, r.stdout


def _cold_cache_env() -> dict:
    """The children's environment with an empty jamctl disk cache of its own (a first run)."""
    return {**ENV, "JAMCTL_CACHE_DIR": tempfile.mkdtemp(prefix="jamctl-cold-")}


def _pair(name: str, a: list[str], b: list[str], repeats: int, cold: bool = False) -> dict:
    """Alternate ``a`` and ``b`` ``repeats`` times after one untimed run of each; medians and
    the last outputs. ``cold``: every run of ``b`` starts with an empty disk cache."""
    _timed(a), _timed(b)
    ta, tb, out_a, out_b = [], [], "", ""
    for _ in range(repeats):
        t, out_a = _timed(a)
        ta.append(t)
        env = _cold_cache_env() if cold else None
        t, out_b = _timed(b, env)
        tb.append(t)
        if env is not None:
            shutil.rmtree(env["JAMCTL_CACHE_DIR"], ignore_errors=True)
    ma, mb = statistics.median(ta), statistics.median(tb)
    log.info(f"  {name}: {ma:.3f} s vs {mb:.3f} s (medians of {repeats})")
    return {"a_s": ma, "b_s": mb, "a_runs": ta, "b_runs": tb, "out_a": out_a, "out_b": out_b}


def _pair_ratios(num: list[float], den: list[float]) -> list[float]:
    """Quartiles ``[q1, median, q3]`` of the ratios ``num_i / den_i`` of the alternated pairs:
    each pair ran back to back, so a slow drift of the machine's speed cancels in its ratio."""
    r = sorted(n / d for n, d in zip(num, den))
    if len(r) < 2:
        return [r[0]] * 3
    q1, q2, q3 = statistics.quantiles(r, n=4, method="inclusive")
    return [q1, q2, q3]


def _jamctl(*args) -> list[str]:
    return [PY, "-m", "jamctl.cli", *args]


def run(out, repeats: int = 5, shapes: int = 200) -> dict:
    from pathlib import Path

    res: dict = {"repeats": repeats, "python": sys.version.split()[0]}
    # 1. start-up of the critical command against importing its two libraries
    p = _pair(
        "critical start-up",
        [PY, "-c", "import casadi, numpy"],
        _jamctl("critical", "--rg", "0.6", "--levels", "1.1", "--json"),
        repeats,
    )
    res["critical_startup"] = {
        "import_casadi_numpy_s": p["a_s"],
        "jamctl_critical_s": p["b_s"],
        "ratio_jamctl_over_import": p["b_s"] / p["a_s"],
        "ratio_pair_quartiles": _pair_ratios(p["b_runs"], p["a_runs"]),
        "aim": "<= 2",
    }
    # 2. a batch of shapes, p = sigma_n, against the plain SciPy script
    rg = ",".join(repr(float(v)) for v in np.linspace(0.05, 0.95, shapes))
    p = _pair(
        f"critical {shapes} shapes",
        _peer("scipy_critical", "0.05", "0.95", str(shapes), "1.1,1.13", "0"),
        _jamctl(
            "critical",
            "--rg",
            rg,
            "--levels",
            "1.1,1.13",
            "--set",
            "normal_stress_coupling=false",
            "--json",
        ),
        repeats,
    )
    A, B = json.loads(p["out_a"]), json.loads(p["out_b"])
    diff = max(
        abs(x["tau_cr_max_ratio"] - y["tau_cr_max_ratio"]) / y["tau_cr_max_ratio"]
        for x, y in zip(A, B)
    )
    res["critical_batch"] = {
        "shapes": shapes,
        "scipy_s": p["a_s"],
        "jamctl_s": p["b_s"],
        "ratio_scipy_over_jamctl": p["a_s"] / p["b_s"],
        "ratio_pair_quartiles": _pair_ratios(p["a_runs"], p["b_runs"]),
        "aim": ">= 8",
        "max_rel_diff_tau_cr_max": diff,
    }
    # the same at the peer's tolerance (jamctl's default is 1e-12; SciPy runs at rtol 1e-10)
    p = _pair(
        f"critical {shapes} shapes, --tol 1e-10",
        _peer("scipy_critical", "0.05", "0.95", str(shapes), "1.1,1.13", "0"),
        _jamctl("critical", "--rg", rg, "--levels", "1.1,1.13", "--set",
                "normal_stress_coupling=false", "--json", "--tol", "1e-10"),
        repeats,
    )  # fmt: skip
    res["critical_batch_tol_1e-10"] = {
        "scipy_s": p["a_s"],
        "jamctl_s": p["b_s"],
        "ratio_scipy_over_jamctl": p["a_s"] / p["b_s"],
        "ratio_pair_quartiles": _pair_ratios(p["a_runs"], p["b_runs"]),
    }
    # 3./4. the layered band (256 cells, to t_hat = 300) and the homogeneous Fig. 4 case
    for key, scene, cells, t_end, level, band, t_check, reltols in (
        ("band_256", "band", 256, 300.0, "1.3", "1", 300.0, ("1e-7", "1e-8", "1e-9", "1e-10")),
        ("fig4_case", "fig4", 1, 900.0, "1.1", "0", 300.0, ("1e-7", "1e-8", "1e-10")),
    ):
        scipy = lambda rtol: _peer("scipy_layer", str(cells), str(t_end), level, rtol,  # noqa: E731
                                   band, str(t_check))  # fmt: skip
        ref = json.loads(_timed(scipy("1e-12"))[1])
        entry = {
            "reference": "SciPy DOP853 at rtol 1e-12",
            "gamma_ref": ref["gamma_check"],
            "t_check": t_check,
        }
        peer_error = {
            r: abs(json.loads(_timed(scipy(r))[1])["gamma_check"] - ref["gamma_check"])
            for r in PEER_RTOLS
        }
        entry["peer_error_by_rtol"] = peer_error
        for rt in reltols:
            jam_cmd = [
                PY,
                "-m",
                "jamctl.bench.scripts.jamctl_layer",
                scene,
                str(cells),
                str(t_end),
                level,
                rt,
                str(t_check),
            ]
            eb = abs(json.loads(_timed(jam_cmd)[1])["gamma_check"] - ref["gamma_check"])
            # the peer at its loosest tolerance that is at least as accurate as jamctl
            peer = next((r for r in PEER_RTOLS if peer_error[r] <= eb), PEER_RTOLS[-1])
            p = _pair(f"{key} reltol {rt} (DOP853 rtol {peer})", scipy(peer), jam_cmd, repeats)
            ea = abs(json.loads(p["out_a"])["gamma_check"] - ref["gamma_check"])
            eb = abs(json.loads(p["out_b"])["gamma_check"] - ref["gamma_check"])
            entry[f"jamctl_reltol_{rt}"] = {
                "scipy_dop853_rtol": peer,
                "scipy_dop853_s": p["a_s"],
                "jamctl_api_s": p["b_s"],
                "ratio_scipy_over_jamctl": p["a_s"] / p["b_s"],
                "ratio_pair_quartiles": _pair_ratios(p["a_runs"], p["b_runs"]),
                "error_scipy": ea,
                "error_jamctl": eb,
            }
            if rt == "1e-8":  # the default: also a first run (empty disk cache)
                p = _pair(f"{key} reltol {rt}, cold cache", scipy(peer), jam_cmd, repeats, True)
                entry[f"jamctl_reltol_{rt}_cold_cache"] = {
                    "scipy_dop853_s": p["a_s"],
                    "jamctl_api_s": p["b_s"],
                    "ratio_scipy_over_jamctl": p["a_s"] / p["b_s"],
                    "ratio_pair_quartiles": _pair_ratios(p["a_runs"], p["b_runs"]),
                }
        # the CLI with its plots (what `jamctl run` costs), default tolerances
        src = BUNDLED / (
            "layered_disordered_band.toml" if scene == "band" else "fig4_double_reversal.toml"
        )
        cli = []
        for _ in range(repeats + 1):  # the first run untimed (as in _pair)
            cli.append(
                _timed(
                    _jamctl(
                        "run",
                        str(src),
                        "--out",
                        str(Path(out) / f"cli_{key}"),
                        "--quiet",
                        "--overwrite",
                        "--set",
                        f"cells={cells}",
                    )
                )[0]
            )
        entry["jamctl_cli_with_plots_s"] = statistics.median(cli[1:])
        entry["cli_note"] = "the whole bundled scene (all its cases and its t_end), with plots"
        res[key] = entry
    return res
