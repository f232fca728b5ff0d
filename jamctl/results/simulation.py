"""The result of a simulation: typed, frozen, with arrays, ``.plot()``, ``.save(dir)`` and
``.to_dict()``; :func:`load_result` reads a saved result back.

Conventions (as in the files): strain and rates are positive in the direction of the traction
applied right after ``t_hat = 0``; rates are ``d gamma / d t_hat``; tractions are levels
``tau_b / tau_cr^s`` (signed); stresses in units of ``sigma_n``. ``save`` writes exactly what the
CLI writes (the CLI calls it), numbers in CSV as the shortest text that reads back to the same
float, so a saved result loads back bit for bit.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from jamctl.errors import InputError, NotFoundError
from jamctl.io import plots
from jamctl.io.output import file_label, staged_output, write_csv, write_json
from jamctl.model.equations import matrices, vectors
from jamctl.results.readback import altered, guard, read_back_safe

if TYPE_CHECKING:
    from jamctl.results.jobs import JobResult

#: timeseries.csv columns (A_ij: the layer-mean orientation tensor).
TIMESERIES = (
    "case",
    "t_hat",
    "tau_b_ratio",
    "shear_rate",
    "gamma",
    "A_p",
    "tau_cr_ratio",
    "jammed_fraction",
    "A_xx",
    "A_yy",
    "A_zz",
    "A_xy",
    "A_xz",
    "A_yz",
)
_A_COLUMNS = TIMESERIES[8:]  # the full reduction's components, in its order


@read_back_safe
@dataclass(frozen=True, eq=False)
class CaseResult:
    """One loading case of a simulation: recorded arrays (one row per output time; both sides of
    a jump are recorded) and its summary (``summary.json`` ``cases[i]``)."""

    label: str
    t_hat: np.ndarray  #: time t_hat, (K,)
    level: np.ndarray  #: traction tau_b / tau_cr^s, signed, (K,)
    gamma: np.ndarray  #: overall shear strain, (K,)
    shear_rate: np.ndarray  #: overall shear rate d gamma / d t_hat, (K,)
    A_p: np.ndarray  #: layer-mean shear ordering A_xx + A_yy, (K,)
    tau_cr_ratio: np.ndarray  #: layer-mean tau_cr / tau_cr^s (Eq. 7), (K,)
    jammed_fraction: np.ndarray  #: fraction of cells jammed, (K,)
    A: np.ndarray  #: layer-mean orientation tensor, (K, 3, 3)
    summary: dict  #: the case's summary entry (jammed, t_jam, gamma_jam, gamma_cr, ...)
    y: np.ndarray | None = None  #: layered: cell centres y/H, (N,)
    field_shear_rate: np.ndarray | None = None  #: layered: local rate, (K, N)
    field_A_p: np.ndarray | None = None  #: layered: local A_p, (K, N)

    # the summary's scalars as attributes
    @property
    def jammed(self) -> bool:
        return bool(self.summary["jammed"])

    @property
    def t_jam(self) -> float | None:
        return self.summary["t_jam"]

    @property
    def gamma_jam(self) -> float | None:
        return self.summary["gamma_jam"]

    @property
    def gamma_cr(self) -> float | None:
        return self.summary["gamma_cr"]

    @property
    def t_unjam(self) -> float | None:
        return self.summary["t_unjam"]

    @property
    def t_recover(self) -> float | None:
        return self.summary["t_recover"]

    @property
    def events(self) -> list[dict]:
        return self.summary["events"]

    @property
    def layered(self) -> bool:
        return self.y is not None

    def plot(self):
        """Shear rate and strain against t_hat (a ``matplotlib.figure.Figure``)."""
        return plots.rate_strain([self], plots.case_words(self.label))

    def plot_fields(self):
        """Layered cases: local shear rate and A_p over (t_hat, y/H)."""
        self._need_layered()
        return plots.fields(self, f"{plots.case_words(self.label)}: local fields")

    def to_xarray(self):
        """Layered fields as an ``xarray.Dataset`` (dims ``t_hat``, ``y``; extra ``xarray``).

        A jump (a reversal, a jam) is recorded on both sides, so a ``t_hat`` value may repeat."""
        self._need_layered()
        try:
            import xarray as xr
        except ImportError:
            raise InputError(
                "to_xarray: needs the optional extra: pip install 'jamctl[xarray]'"
            ) from None
        return xr.Dataset(
            {
                "shear_rate": (
                    ("t_hat", "y"),
                    self.field_shear_rate,
                    {"long_name": "dgamma/dt_hat"},
                ),
                "A_p": (("t_hat", "y"), self.field_A_p, {"long_name": "shear ordering"}),
                "level": (("t_hat",), self.level, {"long_name": "tau_b / tau_cr^s"}),
                "gamma": (("t_hat",), self.gamma),
            },
            coords={"t_hat": self.t_hat, "y": self.y},
            attrs={"case": self.label, "y_units": "y/H"},
        )

    def to_dict(self) -> dict:
        """The summary and every array (as lists): JSON-ready."""
        out = dict(self.summary)
        for k in (
            "t_hat",
            "level",
            "gamma",
            "shear_rate",
            "A_p",
            "tau_cr_ratio",
            "jammed_fraction",
            "A",
            "y",
            "field_shear_rate",
            "field_A_p",
        ):
            v = getattr(self, k)
            out[k] = None if v is None else np.asarray(v).tolist()
        return out

    def _need_layered(self):
        if self.y is None:
            raise InputError(f"case {self.label}: no fields: the run used the homogeneous model")


@read_back_safe
@dataclass(frozen=True, eq=False)
class SimulationResult:
    """All cases of a simulate scene; ``result["1.1"]`` is a :class:`CaseResult`."""

    scene: str
    description: str
    model: str  #: homogeneous | layered
    orientation: str  #: planar | full
    model_reason: str  #: why this reduction is exact for the scene
    cases: tuple[CaseResult, ...]
    summary: dict = field(repr=False)  #: the whole summary.json

    def __getitem__(self, key: str | int | float) -> CaseResult:
        """A case by its label (``"1.1"``), its level (``1.1``) or its position (``0``, ``-1``)."""
        from jamctl.io.validate import level_key

        allowed = f"allowed: a label ({', '.join(self.labels)}), a level or a position"
        if isinstance(key, (int, np.integer)) and not isinstance(key, bool):
            if -len(self.cases) <= key < len(self.cases):
                return self.cases[key]
            n = len(self.cases)
            raise NotFoundError(f"case {key}: no such position ({n} cases); {allowed}")
        if isinstance(key, (float, np.floating)) and np.isfinite(key):
            key = level_key(float(key))
        for c in self.cases:
            if isinstance(key, str) and c.label == key:
                return c
        raise NotFoundError(f"case {key!r}: no such case; {allowed}")

    def __iter__(self):
        return iter(self.cases)

    def __len__(self) -> int:
        return len(self.cases)

    @property
    def labels(self) -> list[str]:
        return [c.label for c in self.cases]

    def plot(self, name: str | None = None):
        """A figure of the run, as ``save`` writes it: ``rate_strain.png`` (default; Fig. 4-like:
        every case's shear rate and strain against t_hat, titled by the parameters run) or, for
        a layered run, ``fields_<case>.png``."""
        P = self.summary["parameters"]
        if name in (None, "rate_strain.png"):
            model = f"{self.model} model" + (f", {self.summary['model_cells']} cells"
                                             if self.model == "layered" else "")  # fmt: skip
            return plots.rate_strain(self.cases, f"{plots.parameter_title(P)}; {model}")
        fields = {f"fields_{file_label(c.label)}.png": c for c in self.cases}
        if self.model == "layered" and name in fields:
            return self._fields_figure(fields[name])
        names = ["rate_strain.png", *(fields if self.model == "layered" else [])]
        raise NotFoundError(f"no figure {name!r}; figures: {', '.join(names)}")

    def _fields_figure(self, c: CaseResult):
        """A layered case's local shear rate and A_p over (t_hat, y/H), titled by the
        parameters, the case and the model."""
        title = (f"{plots.parameter_title(self.summary['parameters'])}; "
                 f"{plots.case_words(c.label)}; layered model, "
                 f"{self.summary['model_cells']} cells")  # fmt: skip
        return plots.fields(c, title)

    def to_dict(self) -> dict:
        return json.loads(json.dumps(self.summary))

    def save(self, out: str | Path, overwrite: bool = False) -> Path:
        """Write ``summary.json``, ``timeseries.csv``, ``rate_strain.png`` and, for layered runs,
        ``fields.csv`` (+ ``fields_<case>.nc`` where xarray is installed) and ``fields_<case>.png``
        into the directory ``out``, by the rule of :mod:`jamctl.io.output` (a new or empty
        directory, or one jamctl wrote, is replaced as a whole; else ``overwrite`` is needed)."""
        with staged_output(out, overwrite, "simulate", "save: out") as stage:
            self._write(stage)
        return Path(out)

    def _write(self, out: Path) -> None:
        write_json(out / "summary.json", self.summary)
        rows = []
        for c in self.cases:
            comps = vectors(c.A, "full")
            for k in range(len(c.t_hat)):
                rows.append(
                    [
                        c.label,
                        c.t_hat[k],
                        c.level[k],
                        c.shear_rate[k],
                        c.gamma[k],
                        c.A_p[k],
                        c.tau_cr_ratio[k],
                        c.jammed_fraction[k],
                        *comps[k],
                    ]
                )
        write_csv(out / "timeseries.csv", list(TIMESERIES), rows)
        plots.save(self.plot(), out / "rate_strain.png")
        if self.model == "layered":
            frows = []
            for c in self.cases:
                for k in range(len(c.t_hat)):
                    for i in range(len(c.y)):
                        frows.append(
                            [
                                c.label,
                                c.t_hat[k],
                                c.y[i],
                                c.field_shear_rate[k, i],
                                c.field_A_p[k, i],
                            ]
                        )
                plots.save(self._fields_figure(c), out / f"fields_{file_label(c.label)}.png")
                _maybe_netcdf(c, out / f"fields_{file_label(c.label)}.nc")
            write_csv(out / "fields.csv", ["case", "t_hat", "y_over_H", "shear_rate", "A_p"], frows)
        return out


def _maybe_netcdf(case: CaseResult, path: Path) -> None:
    """netCDF of the fields where the optional xarray extra is installed (CSV is the default)."""
    try:
        import xarray  # noqa: F401
    except ImportError:
        return
    case.to_xarray().to_netcdf(path, engine="scipy")


# ---- reading back -------------------------------------------------------------------------------
def _read_csv(path: Path, data: bytes | None) -> tuple[list[str], list[list[str]]]:
    """Header and rows of a CSV file of a result (its bytes ``data``), checked: UTF-8, a header,
    every row as long as the header."""
    import csv  # here: a run that does not read CSV does not import it
    import io

    if data is None:
        raise InputError(f"{path}: file: not found; allowed: a complete result directory")
    try:
        rows = [r for r in csv.reader(io.StringIO(data.decode("utf-8"), newline="")) if r]
    except (UnicodeDecodeError, csv.Error) as e:
        raise InputError(f"{path}: file: not a CSV file of jamctl's ({e})") from None
    if not rows or any(len(r) != len(rows[0]) for r in rows):
        raise InputError(f"{path}: rows: empty or ragged; allowed: a CSV file of jamctl's")
    return rows[0], rows[1:]


def _no_constant(name: str):
    raise ValueError(f"{name} is not JSON")


def load_result(path: str | Path) -> SimulationResult | JobResult:
    """Read back a result directory jamctl wrote (``.save(dir)`` or a command's ``--out``): a
    simulation as a :class:`SimulationResult`; a phase diagram, fit, protocol design, closed
    loop, export or benchmark as its job's result class (:mod:`jamctl.results.jobs`; a
    benchmark other than the work-precision study as a ``JobResult`` of its JSON), by the job its
    marker names. Every file is checked against the marker's digest."""
    import os

    from jamctl.io.output import read_consistent

    if not isinstance(path, (str, os.PathLike)):
        raise InputError(f"load_result: path: {path!r} is not allowed; allowed: the path of a "
                         "result directory")  # fmt: skip
    path = Path(path)
    kind = _saved_job(path)
    if kind is not None:
        from jamctl.results.jobs import load_job

        return load_job(path, kind)
    summary_file = path / "summary.json"
    if not summary_file.is_file():
        raise InputError(
            f"{path}: summary.json: not found; allowed: a directory jamctl wrote (jamctl run, "
            "phase-diagram, calibrate, protocol, control, export or bench, or a result's .save)"
        )
    files = read_consistent(path, ["summary.json", "timeseries.csv", "fields.csv"])
    try:
        summary = json.loads(files["summary.json"].decode("utf-8"), parse_constant=_no_constant)
    except (UnicodeDecodeError, ValueError):
        raise InputError(f"{summary_file}: file: not valid JSON (jamctl writes no NaN or "
                         "Infinity)") from None  # fmt: skip
    ok = isinstance(summary, dict) and isinstance(summary.get("cases"), list)
    if (
        not ok
        or "model" not in summary
        or not all(
            isinstance(c, dict) and isinstance(c.get("label"), str) for c in summary["cases"]
        )
    ):
        raise InputError(
            f"{summary_file}: cases: not a simulation summary (load_result reads "
            "the output of simulate scenes)"
        )
    head, rows = _read_csv(path / "timeseries.csv", files["timeseries.csv"])
    if list(head) != list(TIMESERIES):
        raise InputError(f"{path / 'timeseries.csv'}: header: allowed: {', '.join(TIMESERIES)}")
    try:
        cases = _cases(path, summary, files, head, rows)
        result = SimulationResult(
            scene=summary["scene"],
            description=summary["description"],
            model=summary["model"],
            orientation=summary["orientation"],
            model_reason=summary["model_reason"],
            cases=tuple(cases),
            summary=summary,
        )
    except (ValueError, KeyError, IndexError, TypeError) as e:
        raise altered(path, e) from None
    return guard(result, path)


def _saved_job(path: Path) -> str | None:
    """The job other than a simulation whose marker ``path`` holds (None: a simulation, or no
    readable marker)."""
    from jamctl.io.output import MARKER, read_regular
    from jamctl.results import SAVED_JOBS

    try:
        kind = json.loads(read_regular(path / MARKER) or b"{}").get("written_by")
    except (ValueError, AttributeError):
        return None
    return kind if kind in SAVED_JOBS else None


def _cases(path, summary, files, head, rows) -> list[CaseResult]:
    """The cases of a result directory from its parsed files (:func:`load_result`)."""
    col = {h: i for i, h in enumerate(head)}
    fields: dict[str, list] = {}
    if summary["model"] == "layered":
        _, frows = _read_csv(path / "fields.csv", files["fields.csv"])
        for r in frows:
            fields.setdefault(r[0], []).append([float(v) for v in r[1:]])
    cases = []
    for cs in summary["cases"]:
        mine = np.array([[float(v) for v in r[1:]] for r in rows if r[0] == cs["label"]])
        get = {h: mine[:, col[h] - 1] for h in TIMESERIES[1:]}
        A = matrices(np.stack([get[name] for name in _A_COLUMNS], axis=1), "full")
        extra: dict[str, Any] = {}
        if cs["label"] in fields:
            F = np.array(fields[cs["label"]])
            y = np.unique(F[:, 1])
            K = len(mine)
            extra = {
                "y": y,
                "field_shear_rate": F[:, 2].reshape(K, len(y)),
                "field_A_p": F[:, 3].reshape(K, len(y)),
            }
        cases.append(
            CaseResult(
                label=cs["label"],
                t_hat=get["t_hat"],
                level=get["tau_b_ratio"],
                gamma=get["gamma"],
                shear_rate=get["shear_rate"],
                A_p=get["A_p"],
                tau_cr_ratio=get["tau_cr_ratio"],
                jammed_fraction=get["jammed_fraction"],
                A=A,
                summary=cs,
                **extra,
            )
        )
    return cases
