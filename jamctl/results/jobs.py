"""Result objects of the jobs other than simulation (:mod:`.simulation` has those): the critical
shear of a shape, and the jobs whose native output is a set of files (phase diagram, protocol
design, closed-loop control, export, work-precision study, calibration).
"""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import numpy as np

from jamctl.errors import InputError, NotFoundError
from jamctl.io import plots
from jamctl.model import equations
from jamctl.results.readback import file_path, read_back_safe


# ---- strain space ------------------------------------------------------------------------------
class LevelTable(dict):
    """``{level: value}`` of the levels computed; a level that was not computed is a
    :class:`NotFoundError` naming the ones that were (a ``KeyError`` too)."""

    def __missing__(self, key):
        have = ", ".join(f"{k:g}" for k in self) or "none"
        raise NotFoundError(f"gamma_cr[{key!r}]: no such level (computed: {have}); allowed: a "
                            "level passed as levels=[...]")  # fmt: skip


@dataclass(frozen=True, eq=False)
class CriticalShear:
    """Critical shear of one grain shape after a reversal from steady shear (strain space).

    Ratios are ``tau_cr / tau_cr^s`` (Eq. 7 over its steady value); strains are after the
    reversal. ``gamma_cr[level]`` is the first strain where ``tau_cr`` reaches ``level
    tau_cr^s`` (``0.0``: jams at once; ``None``: never)."""

    rg: float
    tau_cr_max_ratio: float
    gamma_at_max: float
    tau_cr_min_ratio: float | None
    gamma_at_min: float | None
    tau_cr_0_ratio: float  #: just after the reversal (the pressure jump)
    gamma_cr: dict[float, float | None]
    steady_A: np.ndarray  #: steady orientation before the reversal, 3x3
    steady_stable: bool
    normal_stress_coupling: bool
    mu_s: float
    record: dict = field(repr=False)  #: the ``jamctl critical --json`` object
    tol: float = 1e-12  #: relative tolerance of the strain-space solves
    shape: tuple = equations.DEFAULT_SHAPE  #: the Eq. (5) shape vector (``SHAPE_VECTOR``)
    #: exact derivatives ``{quantity: {parameter: value}}`` (``sensitivities=True``), else None
    sensitivities: dict | None = None

    @property
    def _reversal(self):
        """The strain path of this shape (built on first use: curves are not always wanted)."""
        return _reversal(self.rg, self.mu_s, self.normal_stress_coupling, self.tol, self.shape)

    def curve(self, gamma: Sequence[float] | np.ndarray) -> np.ndarray:
        """``tau_cr / tau_cr^s`` at the strains ``gamma`` (>= 0), integrated by CVODES."""
        try:
            g = np.atleast_1d(np.asarray(gamma, float))
        except (TypeError, ValueError):
            g = np.array([np.nan])  # not numbers: refused below
        if g.ndim != 1 or np.any(~np.isfinite(g)) or np.any(g < 0):
            raise InputError("curve: gamma: allowed: a strain or a list of strains, finite, >= 0")
        R = self._reversal
        out = np.empty_like(g)
        order = np.argsort(g)
        a, g_prev = R.a0, 0.0
        for k in order:
            a = R.state(g[k], a_from=a, gamma_from=g_prev)
            g_prev = g[k]
            out[k] = R.ratio(a)
        return out

    def curves(self, gamma_end: float = 20.0, points: int = 400):
        """Figs. 2 and 3 for this shape: ``(gamma, tau_cr/tau_cr^s, A_p/A_p^s)`` on a uniform
        strain grid (one CVODES path with dense output)."""
        from jamctl.io import validate as v

        gamma_end = v.number("gamma_end", gamma_end, v.POSITIVE)
        points = v.number("points", points, v.Range(2, 10**6, integer=True))
        gam, tau, ap, _ = self._reversal.curves(gamma_end, points)
        return np.asarray(gam), np.asarray(tau), np.asarray(ap)

    def plot(self, gamma_end: float = 20.0):
        """Fig. 2-like: ``tau_cr / tau_cr^s`` against strain, with the levels and extrema."""
        from jamctl.io import validate as v

        gamma_end = v.number("gamma_end", gamma_end, v.POSITIVE)
        gam = np.linspace(0.0, gamma_end, 400)
        fig, ax = plots.subplots(figsize=(7, 4.5))
        ax.plot(gam, self.curve(gam), color="C0", label=rf"$r_g$ = {self.rg:g}")
        if self.gamma_at_max is not None:  # None: flat to round-off (solvers.critical.is_flat)
            ax.plot(
                [self.gamma_at_max],
                [self.tau_cr_max_ratio],
                "v",
                color="C3",
                label=f"max {self.tau_cr_max_ratio:.4f}",
            )
        for (lv, g), st in zip(self.gamma_cr.items(), plots.styles()):
            ax.axhline(lv, color="grey", ls=st["ls"], lw=0.8)
            if g is not None:
                ax.plot([g], [lv], "o", color=st["color"],
                        label=rf"$\gamma_{{cr}}$({lv:g}) = {g:.4f}")  # fmt: skip
        ax.set_xlabel(r"shear strain after the reversal $\gamma$")
        ax.set_ylabel(r"critical shear $\tau_{cr}/\tau_{cr}^s$ (Eq. 7)")
        from jamctl.provenance import scene_keys

        keys = {**scene_keys(self.record["provenance"]["model"]), "rg": self.rg}
        ax.set_title(plots.wrap(plots.parameter_title(keys, flow=False)), fontsize=9)
        ax.legend(fontsize=8)
        return fig

    def to_dict(self) -> dict:
        return dict(self.record)

    def save(self, out: str | Path, overwrite: bool = False) -> Path:
        """Write ``critical.json`` (this record, as ``jamctl critical --json`` prints it) and
        ``tau_cr.png`` into ``out`` (the rule of :mod:`jamctl.io.output`)."""
        from jamctl.io.output import staged_output, write_json

        with staged_output(out, overwrite, "critical", "save: out") as stage:
            write_json(stage / "critical.json", self.record)
            plots.save(self.plot(), stage / "tau_cr.png")
        return Path(out)


@cache
def _reversal(rg: float, mu_s: float, coupling: bool, tol: float, shape: tuple):
    from jamctl.solvers.critical import Reversal

    return Reversal(rg, mu_s, coupling, tol=tol, shape=shape)


def _png(name: str | None) -> str | None:
    """A figure's file name: ``"protocol"`` is ``"protocol.png"``."""
    return name if name is None or name.endswith(".png") else f"{name}.png"


# ---- jobs that write files ---------------------------------------------------------------------
@read_back_safe
@dataclass(frozen=True, eq=False)
class JobResult:
    """The result of a job whose native output is a set of files (phase diagram, protocol,
    export): ``data`` is its JSON summary, ``files`` the file contents by name."""

    kind: str
    data: dict
    files: dict[str, bytes] = field(repr=False)

    def __init_subclass__(cls, **kw):  # every result class follows the read-back rule
        super().__init_subclass__(**kw)
        read_back_safe(cls)

    def __getitem__(self, key: str):
        try:
            return self.data[key]
        except (KeyError, TypeError):
            raise NotFoundError(
                f"{self.kind} result: {key!r}: no such entry; allowed: "
                f"{', '.join(map(str, self.data))}"
            ) from None

    def to_dict(self) -> dict:
        return dict(self.data)

    def save(self, out: str | Path, overwrite: bool = False) -> Path:
        """Write every file of the job into the directory ``out`` (the rule of
        :mod:`jamctl.io.output`: replaced as a whole; a foreign directory needs ``overwrite``)."""
        from jamctl.io.output import staged_output

        with staged_output(out, overwrite, self.kind, "save: out") as stage:
            for name, blob in self.files.items():
                (stage / name).write_bytes(blob)
        return Path(out)

    def table(self, name: str) -> dict[str, np.ndarray]:
        """A CSV file of the job (``name`` with or without ``.csv``) as columns (numbers as float
        arrays, empty cells as NaN)."""
        import csv
        import io

        if f"{name}.csv" in self.files:
            name = f"{name}.csv"  # "residuals" for residuals.csv
        if name not in self.files or not name.endswith(".csv"):  # JSON: ``data``; PNG: plot()
            csvs = [n for n in self.files if n.endswith(".csv")]
            raise NotFoundError(f"no table {name!r}; tables: {', '.join(csvs)}")
        rows = list(csv.reader(io.StringIO(self.files[name].decode())))
        cols = {}
        for k, head in enumerate(rows[0]):
            vals = [r[k] for r in rows[1:]]
            try:
                cols[head] = np.array([float(x) if x != "" else np.nan for x in vals])
            except ValueError:
                cols[head] = np.array(vals)
        return cols

    def plot(self, name: str | None = None):
        """The job's figure ``name`` (with or without ``.png``; default: the first PNG) as a
        ``Figure``."""
        import io

        from matplotlib.image import imread

        pngs = [n for n in self.files if n.endswith(".png")]
        if not pngs:
            why = " (it was computed with figure=False)" if self.kind == "calibrate" else ""
            raise NotFoundError(f"{self.kind} result: no figure{why}")
        name = _png(name) or pngs[0]
        if name not in self.files:
            raise NotFoundError(f"no figure {name!r}; figures: {', '.join(pngs)}")
        try:
            img = imread(io.BytesIO(self.files[name]), format="png")
        except (OSError, SyntaxError, ValueError):  # Pillow's errors for a file not a PNG
            raise InputError(f"{file_path(self, name)}: not a PNG image; allowed: the figure as "
                             "jamctl drew it") from None  # fmt: skip
        h, w = img.shape[:2]
        fig, ax = plots.subplots(figsize=(w / plots.DPI, h / plots.DPI))
        ax.imshow(img)
        ax.set_axis_off()
        return fig


@dataclass(frozen=True, eq=False)
class ExportResult(JobResult):
    """The exported functions (``data`` is ``manifest.json``): names, parameter orders, the
    check report, and each function loadable as a CasADi Function."""

    @property
    def functions(self) -> list[str]:
        return [f["name"] for f in self.data["functions"]]

    @property
    def parameter_order(self) -> dict:
        return dict(self.data["parameter_order"])

    @property
    def check(self) -> dict | None:
        """The finite-difference check report (``check=True``), else None."""
        return self.data.get("check")

    def function(self, name: str):
        """The exported CasADi Function ``name`` (from its ``.casadi`` file)."""
        import casadi as ca

        key = f"{name}.casadi"
        if key not in self.files:
            raise NotFoundError(f"{name}: not exported; allowed: {', '.join(self.functions)}")
        with tempfile.TemporaryDirectory() as d:  # CasADi loads its binary format from files
            path = Path(d) / key
            path.write_bytes(self.files[key])
            try:
                return ca.Function.load(str(path))
            except RuntimeError:  # only a read-back file can differ from what CasADi wrote
                raise InputError(f"{file_path(self, key)}: not a CasADi Function file; allowed: "
                                 "the file as jamctl exported it") from None  # fmt: skip


@dataclass(frozen=True, eq=False)
class WorkPrecisionResult(JobResult):
    """The work-precision study (``data`` is its summary.json): the runs as a table, the
    ratios at equal error and the observed orders."""

    @property
    def runs(self) -> dict[str, np.ndarray]:
        """``work_precision.csv`` as columns (study, method, knob, quantity, value, error,
        time_s)."""
        return self.table("work_precision.csv")

    @property
    def ratios_at_equal_error(self) -> dict:
        return dict(self.data["ratios_at_equal_error"])


@dataclass(frozen=True, eq=False)
class PhaseDiagram(JobResult):
    """Jam/flow over (r_g, level) and the pre-shear threshold, with their arrays."""

    @property
    def rg(self) -> np.ndarray:
        return self.table("phase_boundary.csv")["rg"]

    @property
    def tau_cr_max_ratio(self) -> np.ndarray:
        """The boundary: a reversal at a level below it jams (continuation in r_g)."""
        return self.table("phase_boundary.csv")["tau_cr_max_ratio"]

    @property
    def gamma_at_max(self) -> np.ndarray:
        return self.table("phase_boundary.csv")["gamma_at_max"]

    @property
    def levels(self) -> np.ndarray:
        return np.unique(self.table("phase_map.csv")["tau_b_ratio"])

    @property
    def gamma_cr(self) -> np.ndarray:
        """(levels, r_g): the strain at which a reversal jams, NaN where it flows."""
        m = self.table("phase_map.csv")
        return m["gamma_cr"].reshape(len(self.rg), len(self.levels)).T

    def preshear(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(r_g, gamma_0, threshold (gamma_0, r_g))`` after a pre-shear from isotropy."""
        t = self.table("preshear_threshold.csv")
        rg, g0 = np.unique(t["rg"]), np.unique(t["gamma0"])
        return rg, g0, t["threshold_ratio"].reshape(len(g0), len(rg))

    @property
    def band(self) -> dict[str, np.ndarray] | None:
        """With ``uncertainty``: the boundary's band as arrays (``rg``, ``tau_cr_max_ratio`` at
        the mean, ``linear_sd``, ``sample_sd``, ``sample_q025``, ``sample_q975``, ...)."""
        if "phase_uncertainty.csv" not in self.files:
            return None
        return self.table("phase_uncertainty.csv")

    def plot(self, name: str | None = None):
        """The phase diagram (default) or ``"preshear_threshold.png"``, drawn from the arrays."""
        from jamctl.provenance import scene_keys

        m = self.data["provenance"]["model"]
        who = plots.parameter_title(scene_keys(m), flow=False)
        name = _png(name)
        if name in (None, "phase_diagram.png"):
            return plots.phase_map(self.rg, self.levels, self.gamma_cr, self.tau_cr_max_ratio,
                                   m["normal_stress_coupling"], who)  # fmt: skip
        if name == "preshear_threshold.png":
            return plots.preshear(*self.preshear(), who)
        return super().plot(name)


@dataclass(frozen=True, eq=False)
class ProtocolDesign(JobResult):
    """A designed and verified traction schedule, with its simulated response."""

    @property
    def value(self) -> float:
        return self.data["value"]

    @property
    def verified(self) -> bool:
        return bool(self.data["verified"])

    @property
    def schedule(self) -> np.ndarray:
        """(K + 1, 2): t_hat and the signed level tau_b/tau_cr^s at the nodes."""
        return np.array(self.data["schedule"], float)

    @property
    def response(self) -> dict[str, np.ndarray]:
        """The verification's simulated path (``protocol.csv`` columns)."""
        return self.table("protocol.csv")

    def plot(self, name: str | None = None):
        """Schedule, simulated shear rate and ``tau_cr/|tau_b|`` against the margin bound (a robust
        design: its stored figure, the schedules and every scenario's margin)."""
        name = _png(name)
        if name not in (None, "protocol.png") or "nominal" in self.data:
            return super().plot(name or "protocol.png")
        d, r = self.data, self.response
        base = {k: b["level"] for k, b in d["baseline_details"].items()}
        from jamctl.provenance import scene_keys

        who = plots.parameter_title(scene_keys(d["provenance"]["model"]))
        title = f"{who}: {d['objective']} = {d['value']:.5g}, verified = {d['verified']}"
        return plots.protocol(
            self.schedule[:, 0],
            np.abs(self.schedule[:, 1]),
            base,
            r["t_hat"],
            r["shear_rate"],
            r["margin"],
            d["margin"],
            title,
        )


@dataclass(frozen=True, eq=False)
class ControlResult(JobResult):
    """A closed loop (``control.json`` as ``data``): one row per sample in :attr:`steps`,
    columns as arrays by :meth:`column`, the summary and the open-loop comparison."""

    @property
    def steps(self) -> list[dict]:
        return self.data["steps"]

    @property
    def summary(self) -> dict:
        """``jammed``, ``goal_reached``, ``work``, ``min_true_margin``, estimation error, solve
        times of the closed loop on the scene's plant."""
        return self.data["summary"]

    @property
    def comparison(self) -> dict:
        """The open-loop designs on the same plant: ``{nominal, robust?: {jammed, ...}}``."""
        return self.data["comparison"]

    @property
    def plants(self) -> dict | None:
        """``--plants N``: per-plant records and counts per strategy (else None)."""
        return self.data.get("plants")

    def column(self, name: str) -> np.ndarray:
        """One quantity over the samples (``t_hat``, ``level``, ``A_p_true``, ...; NaN where a
        sample has none, e.g. nothing is measured at the reversal)."""
        row = self.steps[0]
        if name not in row:
            names = ", ".join(k for k, x in row.items() if not isinstance(x, dict))
            raise NotFoundError(f"{name!r}; allowed: {names}")
        return np.array([np.nan if r[name] is None else r[name] for r in self.steps], float)

    def plot(self, name: str | None = None):
        """Traction, shear rate, A_p and margin over the samples (``control.png``)."""
        name = _png(name)
        if name not in (None, "control.png"):
            return super().plot(name)
        from jamctl.provenance import scene_keys

        ctl = self.data["provenance"]["solver"]
        who = plots.parameter_title(scene_keys(self.data["provenance"]["model"]))
        return plots.control(
            self.steps,
            ctl["control"]["margin"],
            f"model {who}; estimator {ctl['estimator']['kind']}",
        )


@dataclass(frozen=True, eq=False)
class CalibrationResult(JobResult):
    """A fit of the model to data: ``calibration.json`` as ``data``, and its pieces by name."""

    @property
    def parameters(self) -> dict[str, dict]:
        """``{name: {value, stderr, ci95, ci95_outside_bounds, start, bound_active}}``."""
        return self.data["parameters"]

    @property
    def values(self) -> dict[str, float]:
        return {k: p["value"] for k, p in self.parameters.items()}

    @property
    def status(self) -> str:
        """``ok``, ``lack of fit: ...``, ``unidentifiable: ...`` or ``no degrees of freedom``."""
        return self.data["status"]

    @property
    def correlation(self) -> np.ndarray | None:
        """The correlation matrix (NaN where a parameter is unidentifiable), or None."""
        c = self.data["correlation"]
        return None if c is None else np.array([[np.nan if x is None else x for x in row]
                                                for row in c], float)  # fmt: skip

    @property
    def identifiability(self) -> dict:
        return self.data["identifiability"]

    def fitted_scene(self):
        """The ``kind = "critical"`` scene of the fitted model (``fitted.toml``), loaded."""
        from jamctl.io.scene import load_scene

        with tempfile.TemporaryDirectory(prefix="jamctl-fit-") as d:
            path = Path(d) / "fitted.toml"
            path.write_bytes(self.files["fitted.toml"])
            return load_scene(path)


# ---- reading a saved job back ------------------------------------------------------------------
def load_job(path: Path, kind: str) -> JobResult:
    """The result of job ``kind`` (a key of :data:`jamctl.results.SAVED_JOBS`) from the
    directory ``path`` it was saved to: the files its marker lists, each checked against the
    marker's digest."""
    import json

    from jamctl.io.output import MARKER, read_consistent, read_regular
    from jamctl.results import SAVED_JOBS
    from jamctl.results.readback import guard
    from jamctl.results.simulation import _no_constant

    cls, main = SAVED_JOBS[kind]
    marker = json.loads(read_regular(path / MARKER))
    names = sorted(marker.get("sha512") or (p.name for p in path.iterdir() if p.is_file()
                                             and p.name != MARKER))  # fmt: skip
    files = read_consistent(path, [n for n in names if n != MARKER])
    if kind == "bench" and main not in files:  # a benchmark other than the work-precision study
        jsons = [n for n in files if n.endswith(".json")]
        cls, main = ("JobResult", jsons[0]) if len(jsons) == 1 else (cls, main)
    if files.get(main) is None:
        raise InputError(f"{path / main}: file: not found; allowed: a complete result directory")
    try:
        data = json.loads(files[main].decode("utf-8"), parse_constant=_no_constant)
    except (UnicodeDecodeError, ValueError):
        raise InputError(f"{path / main}: file: not valid JSON (jamctl writes no NaN or "
                         "Infinity)") from None  # fmt: skip
    if not isinstance(data, dict):
        raise InputError(f"{path / main}: file: not the {kind} result jamctl writes")
    return guard(globals()[cls](kind=kind, data=data, files=files), path)
