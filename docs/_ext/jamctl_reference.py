"""Sphinx extension: the reference pages generated from jamctl itself, so they cannot drift.

* ``reference/_generated/scene_keys.md``: every typed scene key from the settings dataclasses
  (``jamctl.io.settings``): its default, its allowed values (the same objects validation uses)
  and its field documentation;
* ``reference/_generated/cli.md``: every command's ``--help``, from the CLI's own parser;
* ``gallery/*.ipynb``: the notebooks, copied from ``notebooks/`` (executed by myst-nb).
"""

from __future__ import annotations

import json
import shutil
from dataclasses import fields
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _allowed(allowed) -> str:
    from jamctl.io import validate as v

    if isinstance(allowed, v.Range):
        return allowed.words()
    if allowed is bool:
        return "true or false"
    if isinstance(allowed, tuple):
        return ", ".join(f"`{a}`" for a in allowed)
    doc = (allowed.__doc__ or "").strip().splitlines()
    return doc[0] if doc else "see the description"


def _default(value) -> str:
    if value is None:
        return "unset"
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    if isinstance(value, str):
        return f'`"{value}"`'
    return f"`{value!r}`"


def scene_keys() -> str:
    from jamctl.io.control_settings import ControlSettings, EstimatorSettings
    from jamctl.io.settings import InitialState, Parameters, ProtocolSettings, SolverSettings

    out = ["# Scene keys (generated)", "",
           "Generated from the typed settings that validate every scene, `--set` and API "
           "keyword: the allowed values are the ones checked.", ""]  # fmt: skip
    for cls in (Parameters, SolverSettings, InitialState, ProtocolSettings, ControlSettings,
                EstimatorSettings):  # fmt: skip
        out += [f"## `[{cls.TABLE}]`", "", (cls.__doc__ or "").strip().replace("``", "`"), "",
                "| key | default | allowed | meaning |", "| --- | --- | --- | --- |"]  # fmt: skip
        for f in fields(cls):
            meaning = f.metadata["doc"].replace("|", "\\|")
            out.append(f"| `{f.name}` | {_default(f.default)} | "
                       f"{_allowed(f.metadata['allowed'])} | {meaning} |")  # fmt: skip
        out.append("")
    return "\n".join(out) + "\n"


def cli() -> str:
    from jamctl.cli import _parser

    ap = _parser()
    sub = ap._subparsers._group_actions[0].choices
    out = ["# Command line (generated)", "",
           "Generated from the parser of the `jamctl` command: exactly what `--help` prints.", "",
           "## `jamctl`", "", "```text", ap.format_help().rstrip(), "```", ""]  # fmt: skip
    for name, p in sub.items():
        out += [f"## `jamctl {name}`", "", "```text", p.format_help().rstrip(), "```", ""]
    return "\n".join(out) + "\n"


def _fmt(x) -> str:
    if isinstance(x, bool) or x is None:
        return str(x).lower()
    if isinstance(x, float):
        return f"{x:.4g}"
    if isinstance(x, (list, tuple)) and all(isinstance(v, (int, float)) for v in x) and x:
        return " / ".join(f"{v:.3g}" for v in x)
    return str(x).replace("|", "\\|")


def _flat(d: dict, prefix: str = "", depth: int = 2) -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and depth > 1:
            out.update(_flat(v, f"{key}.", depth - 1))
        elif not isinstance(v, (dict, list)) or (
            isinstance(v, list) and len(v) <= 4 and all(isinstance(x, (int, float)) for x in v)
        ):
            out[key] = v
    return out


def benchmarks(folder: Path) -> str:
    """Tables of the ``jamctl bench`` output files committed in ``folder`` (each dated, with
    its machine and versions): every entry with its scalar results, as measured."""
    out = ["# Measured benchmarks (generated)", "",
           "Generated from the JSON files that `jamctl bench` wrote (committed under "
           "`docs/_data/bench/`); nothing here is typed by hand. Ratios carry over between "
           "machines better than absolute times.", ""]  # fmt: skip
    for path in sorted(folder.glob("*.json")):
        doc = json.loads(path.read_text())
        m = doc.get("measured_on", {})
        out += [f"## `{path.name}`", "",
                f"Measured {m.get('date', '(no date)')} on {m.get('machine', '?')} "
                f"({m.get('processor', '')}), jamctl {m.get('jamctl', '?')}, CasADi "
                f"{m.get('casadi', '?')}, NumPy {m.get('numpy', '?')}, SciPy "
                f"{m.get('scipy', '?')}, Python {m.get('python', '?')}.", ""]  # fmt: skip
        top = {k: v for k, v in doc.items() if k != "measured_on"}
        scalars = {k: v for k, v in _flat(top, depth=1).items()}
        rows = {k: _flat(v) for k, v in top.items() if isinstance(v, dict) and _flat(v)}
        if scalars:
            out += ["| setting | value |", "| --- | --- |"]
            out += [f"| `{k}` | {_fmt(v)} |" for k, v in scalars.items()]
            out.append("")
        for name, row in rows.items():
            out += [f"### `{name}`", "", "| quantity | value |", "| --- | --- |"]
            out += [f"| `{k}` | {_fmt(v)} |" for k, v in row.items()]
            out.append("")
        for name, seq in top.items():  # a list of records (e.g. a cost curve): one table
            if isinstance(seq, list) and seq and all(isinstance(r, dict) for r in seq):
                cols = list(dict.fromkeys(k for r in seq for k in _flat(r)))
                out += [f"### `{name}`", "", "| " + " | ".join(f"`{c}`" for c in cols) + " |",
                        "|" + " --- |" * len(cols)]  # fmt: skip
                out += ["| " + " | ".join(_fmt(_flat(r).get(c, "")) for c in cols) + " |"
                        for r in seq]  # fmt: skip
                out.append("")
    return "\n".join(out) + "\n"


def control_table(path: Path) -> str:
    """The closed loop's cost per sample from ``jamctl bench control``'s file: per scene,
    interpreted and generated decisions against the plant's sample (medians over alternated
    runs; ratios: median and quartiles of the per-run ratios)."""
    doc = json.loads(path.read_text())
    m = doc["measured_on"]
    out = [f"`jamctl bench control`, measured {m['date']} on {m['machine']}, jamctl "
           f"{m['jamctl']}, CasADi {m['casadi']} ({doc['repeats']} interpreted and "
           f"{doc['repeats']} generated runs alternated; medians over each run's samples, "
           "then over the runs):", "",
           "| scene (plant) | decision | controller | estimator | whole decision | plant's "
           "sample | decision / plant sample |", "|" + " --- |" * 7]  # fmt: skip
    for key, sc in doc.items():
        if not isinstance(sc, dict) or "interpreted" not in sc:
            continue
        plant = sc["plant_model"] + (f", {sc['plant_cells']} cells" if sc["plant_cells"] > 1
                                     else "")  # fmt: skip
        for kind in ("interpreted", "generated"):
            r = sc[kind]
            q = r["decision_over_plant_sample"]
            out.append(
                f"| `{key}` ({plant}) | {kind} | {r['controller_s']:.2g} s | "
                f"{r['estimator_s']:.2g} s | {r['decision_s']:.2g} s | "
                f"{r['plant_sample_s']:.2g} s | {q[1]:.2f} ({q[0]:.2f}–{q[2]:.2f}) |"
            )
    out.append("")
    for key, sc in doc.items():
        if isinstance(sc, dict) and "speed_up" in sc:
            q = sc["speed_up"]
            out.append(
                f"- `{key}`: generated code {q[1]:.2f}× faster per decision "
                f"({q[0]:.2f}–{q[2]:.2f}), the moves equal to "
                f"{sc['max_move_difference']:.1e} (`{sc['codegen_flags']}`)."
            )
    return "\n".join(out) + "\n"


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.exists() or path.read_text() != text:  # unchanged files keep Sphinx's cache
        path.write_text(text)


def generate(app) -> None:
    src = Path(app.srcdir)
    _write(src / "reference" / "_generated" / "scene_keys.md", scene_keys())
    _write(src / "reference" / "_generated" / "cli.md", cli())
    _write(src / "reference" / "_generated" / "benchmarks.md",
           benchmarks(src / "_data" / "bench"))  # fmt: skip
    _write(src / "_generated" / "control_bench.md",
           control_table(src / "_data" / "bench" / "bench_control.json"))  # fmt: skip
    gallery = src / "gallery"
    gallery.mkdir(exist_ok=True)
    for nb in sorted((ROOT / "notebooks").glob("*.ipynb")):
        if not (gallery / nb.name).exists() or (gallery / nb.name).read_bytes() != nb.read_bytes():
            shutil.copy(nb, gallery / nb.name)


def setup(app):
    app.connect("builder-inited", generate)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
