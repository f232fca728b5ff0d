"""Protocol design speed (``jamctl bench protocol``): what a user waits for, whole processes of
``jamctl protocol`` (imports, the solve, the independent verification of every scenario and
midpoint, the files and the figure), run alternately in fresh processes; medians of
``repeats`` pairs and the quartiles of the per-pair ratios.

Rows, all on the bundled scenes:

* the robust scene (5 shapes + 4 midpoints verified) against its nominal design (the same scene
  without ``[protocol.robust]``);
* that nominal design against ``protocol_least_work`` (collocation, 40 intervals);
* the robust design of one scenario (the nominal shape) against the nominal design;
* the cost against the number of scenarios (1, 5, 10, 20 shapes over the same range).
"""

from __future__ import annotations

import json
import re
import statistics
import tempfile
from pathlib import Path

from jamctl.bench.startup import _jamctl, _pair, _pair_ratios, _timed
from jamctl.io.progress import log
from jamctl.io.scene import BUNDLED

ROBUST = BUNDLED / "protocol_robust.toml"
LEAST_WORK = BUNDLED / "protocol_least_work.toml"
#: The scenario counts of the cost curve (shapes spread over the bundled range).
COUNTS = (1, 5, 10, 20)


def variants(where: Path) -> dict[str, Path]:
    """The bundled robust scene as written, without its robust table (the nominal design), with
    one scenario (the nominal shape) and with ``n`` shapes over its range."""
    text = ROBUST.read_text()
    head, _, _ = text.partition("[protocol.robust]")
    out = {"nominal": where / "nominal.toml"}
    out["nominal"].write_text(head)
    for n in COUNTS:
        rng = "rg = [0.6]" if n == 1 else f"rg_range = [0.5, 0.7, {n}]"
        p = where / f"robust_{n}.toml"
        p.write_text(re.sub(r"rg_range = \[0\.5, 0\.7, 5\]", rng, text))
        out[f"robust_{n}"] = p
    return out


def _cmd(scene: Path, out: Path) -> list[str]:
    return _jamctl("protocol", str(scene), "--out", str(out), "--overwrite", "--quiet")


def _solver(out: Path) -> dict:
    return json.loads((out / "protocol.json").read_text())["solver"]


def run(out: Path, repeats: int = 3, quiet: bool = False) -> dict:
    from jamctl.io.output import write_json
    from jamctl.provenance import machine

    say = (lambda m: None) if quiet else (lambda m: log.info("  " + m))
    res: dict = {"repeats": repeats, "what": "whole processes of jamctl protocol, with files"}
    with tempfile.TemporaryDirectory(prefix="jamctl-bench-protocol-") as tmp:
        tmp = Path(tmp)
        sc = variants(tmp)
        o = {k: tmp / f"out_{k}" for k in (*sc, "least_work")}
        sc["least_work"] = LEAST_WORK
        rows = (
            ("robust_over_nominal", "robust_5", "nominal", "<= 3"),
            ("nominal_over_least_work", "nominal", "least_work", "<= 1.5"),
            ("one_scenario_over_nominal", "robust_1", "nominal", "<= 1.2"),
        )
        for key, num, den, aim in rows:
            p = _pair(key, _cmd(sc[den], o[den]), _cmd(sc[num], o[num]), repeats)
            res[key] = {
                "numerator": num, "denominator": den,
                "numerator_s": p["b_s"], "denominator_s": p["a_s"],
                "ratio": p["b_s"] / p["a_s"],
                "ratio_pair_quartiles": _pair_ratios(p["b_runs"], p["a_runs"]),
                "aim": aim,
                "solver": {num: _solver(o[num]), den: _solver(o[den])},
            }  # fmt: skip
            say(f"{key}: {res[key]['ratio']:.2f} (aim {aim})")
        curve = []
        for n in COUNTS:
            k = f"robust_{n}"
            _timed(_cmd(sc[k], o[k]))  # untimed first run, as in every pair
            walls = [_timed(_cmd(sc[k], o[k]))[0] for _ in range(repeats)]
            s = _solver(o[k])
            curve.append({"scenarios": n, "wall_s": statistics.median(walls),
                          "iterations": s["iterations"], "ipopt_s": s["wall_s"],
                          "start": s["start"]})  # fmt: skip
            say(f"{n} scenarios: {curve[-1]['wall_s']:.2f} s, {s['iterations']} iterations")
        five = next(c["wall_s"] for c in curve if c["scenarios"] == 5)
        for c in curve:
            c["over_5_scenarios"] = c["wall_s"] / five
        res["scenario_curve"] = curve
        res["twenty_over_five"] = {"ratio": curve[-1]["over_5_scenarios"], "aim": "<= 4"}
    res["measured_on"] = machine()
    write_json(out / "bench_protocol.json", res)
    return res
