"""Closed-loop control speed (``jamctl bench control``): does a decision keep up with the plant?

For each bundled control scene, the closed loop runs ``repeats`` times interpreted and
``repeats`` times with generated code (``--codegen``'s C, compiled once at the scene's
``control.codegen_flags`` before the timed runs), alternately, in one process. Each run reports
the medians over its samples of the whole decision (estimator, back-off and controller: what
the user waits for between a measurement and the move), of its parts and of the plant's
simulation of one sample (the layered scene's plant: 64 cells). Reported: the medians over the
runs, and the quartiles of the per-run ratios decision / plant sample (a run's two numbers come
from the same minutes of the machine) and interpreted / generated (alternated pairs).
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

from jamctl.bench.startup import _pair_ratios
from jamctl.io.progress import log
from jamctl.io.scene import BUNDLED

#: The scenes measured: the 64-cell layered plant (the keep-up question) and the mismatch one.
SCENES = (BUNDLED / "control_layered.toml", BUNDLED / "control_mismatch.toml")
#: The aim: a decision a small fraction of the time to simulate one sample of the plant.
AIM = "generated decision a small fraction of the 64-cell plant's sample"


def _run(st) -> dict:
    from jamctl.solvers.control.loop import run_closed_loop

    res = run_closed_loop(st)
    s = res["summary"]["solve_s"]
    return {
        "decision_s": s["per_step_median"],
        "controller_s": s["controller_median"],
        "estimator_s": s["estimator_median"],
        "plant_sample_s": s["plant_sample_median"],
        "levels": [r["level"] for r in res["steps"]],
    }


def measure(scene_path: Path, repeats: int, say) -> dict:
    """One scene: the alternated runs, their medians and ratios, the moves' agreement."""
    from jamctl.io.scene import load_scene
    from jamctl.solvers.control import job, setting

    st = setting.read(load_scene(scene_path))
    flags = st.control.codegen_flags
    gen, _ = job.generated(st, "bench control")
    t0 = time.perf_counter()
    _run(gen)  # builds and compiles the generated functions (untimed as a decision)
    compile_run_s = time.perf_counter() - t0
    _run(st)  # the interpreted functions' first use
    runs = {"interpreted": [], "generated": []}
    for k in range(repeats):
        for kind, s in (("interpreted", st), ("generated", gen)):
            runs[kind].append(_run(s))
        say(f"{scene_path.stem} run {k + 1}/{repeats}: decision "
            f"{runs['interpreted'][-1]['decision_s']:.4f} s interpreted, "
            f"{runs['generated'][-1]['decision_s']:.4f} s generated")  # fmt: skip
    cells = st.plant.parameters["cells"] if st.plant.model == "layered" else 1
    out: dict = {"scene": scene_path.stem, "plant_model": st.plant.model, "plant_cells": cells,
                 "samples": st.control.samples, "horizon": st.control.horizon,
                 "window": st.estimator.window, "codegen_flags": flags,
                 "first_generated_run_s": compile_run_s}  # fmt: skip
    for kind, rs in runs.items():
        out[kind] = {
            key: statistics.median(r[key] for r in rs)
            for key in ("decision_s", "controller_s", "estimator_s", "plant_sample_s")
        }
        out[kind]["decision_over_plant_sample"] = _pair_ratios(
            [r["decision_s"] for r in rs], [r["plant_sample_s"] for r in rs]
        )
    out["speed_up"] = _pair_ratios([r["decision_s"] for r in runs["interpreted"]],
                                   [r["decision_s"] for r in runs["generated"]])  # fmt: skip
    out["max_move_difference"] = max(
        abs(a - b)
        for ri, rg in zip(runs["interpreted"], runs["generated"])
        for a, b in zip(ri["levels"], rg["levels"])
    )
    return out


def run(out: Path, repeats: int = 3, quiet: bool = False, scenes=SCENES) -> dict:
    from jamctl.io.output import write_json
    from jamctl.provenance import machine

    say = (lambda m: None) if quiet else (lambda m: log.info("  " + m))
    res: dict = {"repeats": repeats, "aim": AIM,
                 "what": "medians over a run's samples, then over alternated runs"}  # fmt: skip
    for path in scenes:
        res[Path(path).stem] = measure(Path(path), repeats, say)
    res["measured_on"] = machine()
    write_json(out / "bench_control.json", res)
    return res
