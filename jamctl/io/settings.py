"""Typed settings of a scene: one frozen dataclass per table, a docstring per field, and one
validation path (each field's allowed values are declared beside it and checked by
:mod:`jamctl.io.validate`). They read like mappings too (``P["rg"]``, ``dict(P)``).

Defaults the Letter does not give are explained in the documentation (The model, *Default
parameters*).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import MISSING, asdict, dataclass, field, fields
from functools import cache
from typing import Any

import numpy as np

from jamctl.io import validate as v


def _spec(default, allowed, doc: str):
    """A field with its default, its allowed values (a ``validate.Range``, a tuple of choices,
    ``bool``, or a callable checker) and its documentation."""
    return field(default=default, metadata={"allowed": allowed, "doc": doc})


@cache
def _field_names(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in fields(cls))


class Settings(Mapping):
    """Base of the settings tables: validated construction and read-only mapping access."""

    TABLE = ""

    @classmethod
    def defaults(cls) -> dict[str, Any]:
        return {f.name: f.default for f in fields(cls) if f.default is not MISSING}

    @classmethod
    def allowed(cls, name: str):
        """The allowed values of field ``name`` (a ``validate.Range``, choices, ``bool`` or a
        checker): what validation uses, for callers that check values of their own."""
        return next(f.metadata["allowed"] for f in fields(cls) if f.name == name)

    @classmethod
    def docs(cls) -> dict[str, str]:
        """``{key: meaning}`` of every field (for the generated scene reference and ``--help``)."""
        return {f.name: f.metadata["doc"] for f in fields(cls)}

    @classmethod
    def from_table(cls, values: Mapping[str, Any], where: str | None = None):
        """Validate every value of a merged table (defaults filled in) and build the settings."""
        out = {}
        for f in fields(cls):
            key, val, allowed = f"{cls.TABLE}.{f.name}", values[f.name], f.metadata["allowed"]
            if isinstance(allowed, v.Range):
                val = v.number(key, val, allowed, where)
            elif allowed is bool:
                val = v.boolean(key, val, where)
            elif isinstance(allowed, tuple):
                val = v.choice(key, val, allowed, where)
            else:
                val = allowed(key, val, where)
            out[f.name] = val
        settings = cls(**out)
        settings.check(where)
        return settings

    def check(self, where: str | None) -> None:
        """Checks that involve several fields (none by default)."""

    def __getitem__(self, key: str):
        if key not in self._names():
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self) -> Iterator[str]:
        return iter(self._names())

    def __len__(self) -> int:
        return len(self._names())

    @classmethod
    def _names(cls) -> tuple[str, ...]:
        return _field_names(cls)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _optional(allowed):
    """A checker: None, or a number in ``allowed``."""

    def check(key, val, where):
        return None if val is None else v.number(key, val, allowed, where)

    return check


@dataclass(frozen=True)
class Parameters(Settings):
    """``[parameters]``: the model's physical parameters (Eqs. 1, 2, 5 and the layer)."""

    TABLE = "parameters"
    rg: float = _spec(0.6, v.OPEN_UNIT, "aspect ratio r_g = (l - d)/(l + d); r_g < 0: oblate")
    mu_s: float = _spec(0.38, v.POSITIVE, "static friction mu_s of mu(I) = mu_s + mu_1 I^beta")
    mu_1: float = _spec(45.2, v.POSITIVE, "rate sensitivity mu_1 (calibrated; docs: The model)")
    beta: float = _spec(1.0, v.POSITIVE, "exponent beta of mu(I)")
    H_over_d: float = _spec(10.0, v.POSITIVE, "layer half-thickness H in grain diameters d")
    alpha: float = _spec(1.0, v.NON_NEGATIVE, "orientational diffusion alpha, units of d^2")
    normal_stress_coupling: bool = _spec(
        True, bool, "pressure from sigma_yy = -sigma_n (true) or p = sigma_n (false)"
    )
    cells: int = _spec(64, v.Range(1, 100000, integer=True), "finite volumes (layered model)")
    sigma_n: float = _spec(1000.0, v.POSITIVE, "normal traction sigma_n, Pa (outputs: its units)")
    # Eq. (5), opened: the printed constants are the defaults
    lambda_k: float = _spec(5.5, v.POSITIVE, "Eq. 5: lambda = (2/pi) atan(lambda_k r_g)")
    psi_c: float = _spec(0.85, v.POSITIVE, "Eq. 5: psi = psi_c exp(-psi_k r_g^2)")
    psi_k: float = _spec(4.0, v.NON_NEGATIVE, "Eq. 5: psi = psi_c exp(-psi_k r_g^2)")
    eta_c: float = _spec(0.746, v.NON_NEGATIVE, "Eq. 5: eta = eta_c atan(eta_k |r_g|)")
    eta_k: float = _spec(4.266, v.NON_NEGATIVE, "Eq. 5: eta = eta_c atan(eta_k |r_g|)")
    lam: float | None = _spec(
        None, _optional(v.Range(-1, 1)), "lambda given directly (one shape; not with lambda_k)"
    )
    psi: float | None = _spec(
        None, _optional(v.POSITIVE), "psi given directly (one shape; not with psi_c, psi_k)"
    )
    eta: float | None = _spec(
        None, _optional(v.Range(0, 1, False, True)), "eta given directly (not with eta_c, eta_k)"
    )
    rate_magnitude: str = _spec(
        "letter", ("letter", "frobenius"), "D' = sqrt(2 D':D') (letter) or sqrt(D':D')"
    )

    def check(self, where):
        from jamctl.model import admissible

        admissible.check_shapes([self.rg], self.shape_vector(), where or "parameters")

    def shape_vector(self) -> list[float]:
        """The Eq. (5) shape vector every solver carries (``model.SHAPE_VECTOR``)."""
        from jamctl.model.equations import shape_vector

        consts = {k: self[k] for k in ("lambda_k", "psi_c", "psi_k", "eta_c", "eta_k")}
        over = {"lambda": self.lam, "psi": self.psi, "eta": self.eta}
        return shape_vector(consts, over, self.rate_magnitude)


#: Eq. (5) factors that can be given directly, and the constants they then replace.
DIRECT = {"lam": ("lambda", ("lambda_k",)), "psi": ("psi", ("psi_c", "psi_k")),
          "eta": ("eta", ("eta_c", "eta_k"))}  # fmt: skip


def parameters_of(values: Mapping[str, Any], where: str, key: str,
                  name: str | None = None) -> Parameters:  # fmt: skip
    """``values`` checked as a ``[parameters]`` table is (ranges, Eq. 5 admissibility), an error
    naming the scene ``key`` they came from instead: ``key.<parameter>`` for a value out of
    range (``key`` alone for ``name``, the one parameter ``key`` holds), ``key:`` before an
    admissibility message."""
    try:
        return Parameters.from_table(dict(values), where)
    except v.InputError as e:
        msg = str(e).removeprefix(f"{where}: ")
        if name is not None and msg.startswith(f"parameters.{name}: "):
            msg = f"{key}: {msg.removeprefix(f'parameters.{name}: ')}"
        elif msg.startswith("parameters."):
            msg = f"{key}.{msg.removeprefix('parameters.')}"
        else:
            msg = f"{key}: {msg}"
        raise v.InputError(f"{where}: {msg}") from None


def check_direct(given: Mapping[str, Any], where: str | None) -> None:
    """A factor given directly (``lam``, ``psi``, ``eta``) with a constant of the Eq. (5) form
    it replaces (``lambda_k``; ``psi_c``, ``psi_k``; ``eta_c``, ``eta_k``) also given: that
    constant would have no effect, so the pair is refused. ``given``: the keys the user set."""
    for key, (name, consts) in DIRECT.items():
        if given.get(key) is None:
            continue
        for c in consts:
            if c in given:
                raise v.InputError(
                    f"{where + ': ' if where else ''}parameters.{c}: has no effect with "
                    f"parameters.{key}, which gives {name} directly; allowed: one of the two"
                )


#: Smallest jam_margin per unit of reltol: IDAS's error of the stress margin off the orientation
#: path is up to ~2 reltol (measured over beta, shapes, both pressure readings; docs: Simulate a
#: reversal), so at this bound it is at most ~20 % of the tolerance.
MARGIN_PER_RELTOL = 10.0


#: The spatial models and orientation reductions a scene or a keyword may ask for.
MODELS = ("auto", "homogeneous", "layered")
ORIENTATIONS = ("auto", "planar", "full")


@dataclass(frozen=True)
class SolverSettings(Settings):
    """``[solver]``: reductions, tolerances and output of the solvers."""

    TABLE = "solver"
    accuracy: str = _spec(
        "default", ("fast", "default", "precise"), "preset of the tolerances, grid and cells"
    )
    model: str = _spec("auto", MODELS, "spatial model")
    orientation: str = _spec("auto", ORIENTATIONS, "orientation unknowns")
    reltol: float = _spec(1e-8, v.Range(0, 1, True, True), "IDAS relative tolerance")
    abstol: float = _spec(1e-10, v.Range(0, 1, True, True), "IDAS absolute tolerance")
    output_dt: float = _spec(2.0, v.POSITIVE, "t_hat between recorded points")
    jam_criterion: str = _spec(
        "margin", ("margin", "rate"), "jammed when the stress margin (or the rate) is small"
    )
    jam_margin: float = _spec(
        1e-6, v.Range(0, 0.1, True, False), "stress-margin tolerance of the criterion"
    )
    jam_rate_fraction: float = _spec(
        1e-3, v.Range(0, 1, True, True), "rate criterion: jammed at this x the steady rate"
    )
    strain_tol: float = _spec(1e-12, v.Range(1e-14, 1e-2), "tolerance of strain-space solves")
    sensitivities: bool = _spec(
        False, bool, "exact d(t_jam, gamma_jam)/d(parameters) of held reversals in summaries"
    )

    def check(self, where):
        floor = MARGIN_PER_RELTOL * self.reltol * (1 - 1e-12)
        if self.jam_criterion == "margin" and self.jam_margin < floor:
            raise v.InputError(
                f"{where}: solver.jam_margin: {self.jam_margin:g} is below what IDAS resolves at "
                f"reltol {self.reltol:g}; allowed: >= {MARGIN_PER_RELTOL:g} x solver.reltol "
                f"({MARGIN_PER_RELTOL * self.reltol:g})"
            )


def _tensor(key, val, where):
    """None, or a 3x3 orientation tensor: finite, symmetric, trace 1, positive semi-definite."""
    if val is None:
        return None
    if not (isinstance(val, list) and len(val) == 3
            and all(isinstance(r, list) and len(r) == 3 for r in val)):  # fmt: skip
        raise v.InputError(f"{where}: {key}: allowed: a 3x3 list of numbers")
    for i, row in enumerate(val):
        for j, x in enumerate(row):
            v.number(f"{key}[{i}][{j}]", x, v.ANY, where)
    A = np.array(val, float)
    if np.max(np.abs(A - A.T)) > 1e-12:
        raise v.InputError(f"{where}: {key}: not symmetric; allowed: a symmetric tensor")
    if abs(np.trace(A) - 1) > 1e-9:
        raise v.InputError(f"{where}: {key}: trace {np.trace(A):.12g}; allowed: trace 1 "
                           "(to 1e-9)")  # fmt: skip
    if np.min(np.linalg.eigvalsh(A)) < -1e-12:
        raise v.InputError(
            f"{where}: {key}: not positive semi-definite; allowed: an orientation tensor"
        )
    return val


@dataclass(frozen=True)
class InitialState(Settings):
    """``[initial]``: the orientation before t_hat = 0, uniform or with a band across the layer."""

    TABLE = "initial"
    state: str = _spec(
        "steady", ("steady", "isotropic", "tensor"), "steady pre-shear, isotropic, or A"
    )
    A: list | None = _spec(None, _tensor, "3x3 initial tensor with state = tensor")
    band_center: float = _spec(0.0, v.Range(-1, 1), "band centre, y/H")
    band_width: float = _spec(0.0, v.Range(0, 2), "Gaussian band half-width, y/H (0: none)")
    band_disorder: float = _spec(0.0, v.UNIT_INTERVAL, "in the band A -> (1 - d w) A + d w I/3")
    band_rg: float | None = _spec(None, _optional(v.OPEN_UNIT), "aspect ratio at the band centre")

    def check(self, where):
        if self.state == "tensor" and self.A is None:
            raise v.InputError(f'{where}: initial.A: required with state = "tensor"')
        if self.state != "tensor" and self.A is not None:
            raise v.InputError(f'{where}: initial.A: given with state = "{self.state}", which '
                               'ignores it; allowed: with state = "tensor"')  # fmt: skip
        shaped = [k for k, none in (("band_disorder", 0.0), ("band_rg", None), ("band_center", 0.0))
                  if getattr(self, k) != none]  # fmt: skip
        if self.band_width == 0 and shaped:
            raise v.InputError(f"{where}: initial.{shaped[0]}: given with band_width = 0 (no "
                               "band), which ignores it; allowed: with band_width > 0")  # fmt: skip


def _final_time(key, val, where):
    if val == "free":
        return val
    if isinstance(val, str):
        raise v.InputError(
            f'{where}: {key}: {val!r} is not allowed; allowed: a finite number > 0 or "free"'
        )
    return v.number(key, val, v.POSITIVE, where)


def _optional_number(key, val, where):
    return None if val is None else v.number(key, val, v.ANY, where)


def _direction(key, val, where):
    if val is not None and (isinstance(val, bool) or val not in (1, -1)):
        raise v.InputError(f"{where}: {key}: {val!r} is not allowed; allowed: 1, -1 (or unset)")
    return val


def _optional_text(key, val, where):
    if val is not None and not isinstance(val, str):
        raise v.InputError(f"{where}: {key}: {val!r} is not allowed; allowed: a string")
    return val


OBJECTIVES = ("work", "time", "peak", "effort")
METHODS = ("collocation", "multiple-shooting")
SHOOTING = ("rk4", "cvodes")


@dataclass(frozen=True)
class ProtocolSettings(Settings):
    """``[protocol]``: a traction protocol design (docs: Design a traction protocol)."""

    TABLE = "protocol"
    start: str = _spec("steady", ("steady", "jammed", "run"), "state the protocol starts from")
    start_level: float = _spec(1.1, v.POSITIVE, "level of the earlier reversal that jammed")
    direction: int | None = _spec(None, _direction, "traction sign (default +1 steady, -1 jammed)")
    goal_strain: float = _spec(5.0, v.POSITIVE, "reversed strain to reach")
    goal_orientation_tol: float | None = _spec(
        None, _optional(v.POSITIVE), "or: max |A - A_s| to the reversed steady state"
    )
    final_time: float | str = _spec(600.0, _final_time, 'time budget T (t_hat) or "free"')
    T_max: float = _spec(5000.0, v.POSITIVE, "upper bound of T when it is free")
    level_min: float = _spec(1.0, v.NON_NEGATIVE, "lowest traction level")
    level_max: float = _spec(1.6, v.POSITIVE, "highest traction level")
    rate_max: float = _spec(0.01, v.POSITIVE, "bound of |d level / d t_hat|")
    margin: float = _spec(0.02, v.NON_NEGATIVE, "m: |tau_b| >= (1 + m) tau_cr along the path")
    objective: str = _spec("work", OBJECTIVES, "what is minimised")
    smoothness: float = _spec(0.0, v.NON_NEGATIVE, "weight w of sum (level_k+1 - level_k)^2")
    intervals: int = _spec(40, v.Range(4, 400, integer=True), "control intervals K")
    method: str = _spec("collocation", METHODS, "transcription")
    degree: int = _spec(3, v.Range(1, 9, integer=True), "collocation degree")
    shooting: str = _spec(
        "rk4", SHOOTING, "multiple shooting's interval integrator: RK4 steps or adaptive CVODES"
    )
    shooting_steps: int = _spec(4, v.Range(1, 64, integer=True), "RK4 steps per interval")
    verify_slack: float = _spec(  # beyond 0.1 the verification would check next to nothing
        1e-3, v.Range(0, 0.1), "tolerance of the verification (margin absolute, goal relative)"
    )
    level_start: float | None = _spec(None, _optional_number, "fixed level at t_hat = 0+")
    start_run: str | None = _spec(None, _optional_text, "summary.json of an earlier run")
    start_case: str | None = _spec(None, _optional_text, "case label in that summary")

    @property
    def T(self) -> float | None:
        """The time budget, None when free."""
        return None if self.final_time == "free" else self.final_time

    def check(self, where):
        if self.objective == "time" and self.T is not None:
            raise v.InputError(f"{where}: protocol.objective: 'time' needs final_time = \"free\"")
        if self.level_start is not None:
            v.number("protocol.level_start", self.level_start,
                     v.Range(self.level_min, self.level_max), where)  # fmt: skip
        if self.level_min >= self.level_max:
            raise v.InputError(
                f"{where}: protocol.level_min: {self.level_min:g}; allowed: below "
                f"protocol.level_max ({self.level_max:g})"
            )
