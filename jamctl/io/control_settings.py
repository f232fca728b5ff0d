"""Typed settings of a ``kind = "control"`` scene: ``[control]`` (the NMPC), ``[estimator]`` (MHE,
EKF or the true state) and ``[plant]`` (the simulated system under control), each validated once
(:mod:`jamctl.io.settings`' pattern: one frozen dataclass per table, a docstring per field)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from jamctl.io import validate as v
from jamctl.io.settings import InitialState, Parameters, Settings, _spec, parameters_of

#: Model parameters an estimator may estimate beside the orientation (``estimator.estimate``).
ESTIMABLE = ("rg", "mu_s", "mu_1", "H_over_d", "lambda_k", "psi_c", "psi_k", "eta_c", "eta_k")
#: Measured quantities: the overall shear rate and the shear strain (the wall displacement).
MEASURABLE = ("rate", "strain")


def _names(allowed: tuple[str, ...], at_least_one: bool):
    """A checker: a list of distinct names from ``allowed``."""

    def check(key, val, where):
        ok = isinstance(val, (list, tuple)) and all(
            isinstance(x, str) and x in allowed for x in val
        )
        if not ok or len(set(val)) != len(val) or (at_least_one and not val):
            bad = (
                next((x for x in val if x not in allowed), None)
                if isinstance(val, (list, tuple))
                else val
            )
            what = f"{bad!r} is not allowed; " if bad is not None else ""
            raise v.InputError(
                f"{where}: {key}: {what}allowed: a list of distinct names from "
                f"{', '.join(allowed)}{' (at least one)' if at_least_one else ''}"
            )
        return tuple(val)

    return check


@dataclass(frozen=True)
class ControlSettings(Settings):
    """``[control]``: the nonlinear model-predictive controller (docs: Closed-loop control)."""

    TABLE = "control"
    start: str = _spec("steady", ("steady",), "the reversal of a steady shear, as protocols")
    goal_strain: float = _spec(5.0, v.POSITIVE, "reversed strain to reach by final_time")
    final_time: float = _spec(600.0, v.POSITIVE, "time budget T (t_hat)")
    sample: float = _spec(10.0, v.POSITIVE, "t_hat between measurements and control moves")
    horizon: int = _spec(20, v.Range(1, 400, integer=True), "samples predicted (shrinks at T)")
    margin: float = _spec(0.02, v.NON_NEGATIVE, "m: |tau_b| >= (1 + m + back-off) tau_cr(A_hat)")
    confidence: float = _spec(
        0.99, v.Range(0.5, 1, False, True), "one-sided confidence of the back-off (0.5: none)"
    )
    level_min: float = _spec(1.0, v.NON_NEGATIVE, "lowest traction level")
    level_max: float = _spec(1.6, v.POSITIVE, "highest traction level")
    rate_max: float = _spec(0.01, v.POSITIVE, "bound of |d level / d t_hat|")
    objective: str = _spec("work", ("work", "effort"), "what is minimised over the horizon")
    shooting_steps: int = _spec(2, v.Range(1, 64, integer=True), "RK4 steps per sample")
    solver: str = _spec(
        "sqp", ("sqp", "ipopt"), "the NLP solver: warm-started SQP (IPOPT on failure), or IPOPT"
    )
    goal_tolerance: float = _spec(
        0.01, v.Range(0, 1, False, True), "the goal counts as reached within this fraction"
    )
    codegen_flags: str = _spec(
        "-O1", ("-O0", "-O1", "-O2", "-O3"), "C compiler optimisation of --codegen"
    )
    progress_weight: float = _spec(
        100.0, v.POSITIVE, "weight of a strain shortfall on the open-loop plan (work/strain)"
    )

    @property
    def samples(self) -> int:
        """Number of control moves (final_time / sample)."""
        return round(self.final_time / self.sample)

    def check(self, where):
        n = self.final_time / self.sample
        if abs(n - round(n)) > 1e-9 * n or not 4 <= round(n) <= 400:
            raise v.InputError(
                f"{where}: control.sample: {self.sample:g}; allowed: final_time "
                f"({self.final_time:g}) divided into a whole number of samples, 4 to 400"
            )
        if self.horizon > self.samples:
            raise v.InputError(
                f"{where}: control.horizon: {self.horizon} samples ({self.horizon * self.sample:g}"
                f" t_hat) is longer than the remaining time; allowed: at most {self.samples} "
                f"(final_time / sample)"
            )
        if self.level_min >= self.level_max:
            raise v.InputError(
                f"{where}: control.level_min: {self.level_min:g}; allowed: below "
                f"control.level_max ({self.level_max:g})"
            )


@dataclass(frozen=True)
class EstimatorSettings(Settings):
    """``[estimator]``: how the hidden orientation (and listed parameters) are estimated from
    the measurements."""

    TABLE = "estimator"
    kind: str = _spec("mhe", ("mhe", "ekf", "none"), "MHE, EKF baseline, or the true state")
    window: int = _spec(10, v.Range(1, 200, integer=True), "past samples in the MHE window")
    estimate: tuple = _spec((), _names(ESTIMABLE, False), "parameters estimated beside A")
    measure: tuple = _spec(("rate", "strain"), _names(MEASURABLE, True), "what is measured")
    # the orientation's components lie in [-1, 1] (A is positive semidefinite with trace 1),
    # so an sd above 1 says nothing; relative sds are bounded as the plant's noise is
    process_noise: float = _spec(
        1e-3, v.Range(0, 1), "sd of each orientation component's model error per sample"
    )
    strain_noise: float = _spec(
        0.1, v.Range(0, 10), "sd of the strain's model error, relative to a sample's increment"
    )
    prior_sd: float = _spec(
        0.02, v.Range(0, 1, lo_open=True), "sd of the start orientation's components"
    )
    parameter_sd: float = _spec(
        0.1, v.Range(0, 1, lo_open=True), "relative prior sd of estimated parameters"
    )
    noise_floor: float = _spec(
        1e-3,
        v.Range(0, 0.5, lo_open=True),
        "least relative sd assumed of a measurement (noise = 0 included)",
    )

    def check_against(self, samples: int, where):
        """Checks that need the control table: the window fits in the run."""
        if self.kind == "mhe" and self.window > samples:
            raise v.InputError(
                f"{where}: estimator.window: {self.window} samples; allowed: at most the "
                f"{samples} samples of the run (control.final_time / control.sample)"
            )


#: Keys of ``[plant]`` that are not model parameters or initial-state keys.
PLANT_KEYS = {
    "model": ("homogeneous", ("homogeneous", "layered"), "the plant's spatial model"),
    # at a relative sd above 1/2 a measured rate changes sign too often (2 % of samples) for
    # the estimators' relative noise model
    "noise": (0.01, v.Range(0.0, 0.5), "relative sd of every measurement"),
    "seed": (1, v.Range(0, 2**32 - 1, integer=True), "seed of the measurement noise"),
    "reltol": (1e-8, v.Range(1e-12, 1e-4), "the plant simulation's IDAS relative tolerance"),
}
PLANT_INITIAL = ("band_center", "band_width", "band_disorder", "band_rg")


@dataclass(frozen=True)
class PlantSettings:
    """``[plant]``: the system under control, as the controller's model but for the keys given
    (any ``[parameters]`` key; ``band_*`` keys of ``[initial]`` for a layered plant), its model,
    measurement noise and seed. ``spread``: ``{key: [lo, hi]}`` ranges of ``--plants`` draws."""

    parameters: Parameters
    initial: InitialState
    model: str
    noise: float
    seed: int
    reltol: float
    spread: dict

    @classmethod
    def from_table(cls, table: dict, model: Parameters, where: str) -> PlantSettings:
        if not isinstance(table, dict):
            raise v.InputError(f"{where}: plant: must be a table")
        allowed = {*model, *PLANT_KEYS, *PLANT_INITIAL, "spread"}
        for key in table:
            if key not in allowed:
                raise v.InputError(
                    f"{where}: plant.{key}: unknown key; allowed: a [parameters] key, "
                    f"{', '.join([*PLANT_KEYS, *PLANT_INITIAL, 'spread'])}"
                )
        params = Parameters.from_table(
            {**model.to_dict(), **{k: x for k, x in table.items() if k in model}},
            f"{where}: plant",
        )
        init = {**InitialState.defaults(), **{k: table[k] for k in PLANT_INITIAL if k in table}}
        initial = InitialState.from_table(init, f"{where}: plant")
        opts = {}
        for key, (default, rng, _) in PLANT_KEYS.items():
            val = table.get(key, default)
            chk = v.choice if isinstance(rng, tuple) else v.number
            opts[key] = chk(f"plant.{key}", val, rng, where)
        if opts["model"] == "homogeneous" and any(k in table for k in PLANT_INITIAL):
            raise v.InputError(f'{where}: plant.band_*: a band needs model = "layered"')
        spread = _spread(table.get("spread", {}), params, where)
        return cls(parameters=params, initial=initial, spread=spread, **opts)

    def with_parameters(self, values: dict[str, Any], where: str) -> PlantSettings:
        """The same plant with some parameters replaced (one draw of a spread)."""
        from dataclasses import replace

        params = Parameters.from_table({**self.parameters.to_dict(), **values}, where)
        return replace(self, parameters=params)


def _spread(table, params: Parameters, where: str) -> dict:
    """``[plant.spread]``: ``{key: [lo, hi]}`` uniform ranges of numeric model parameters, and/or
    ``calibration = "calibration.json"``: normal draws from a fit's values and covariance."""
    if not isinstance(table, dict):
        raise v.InputError(f"{where}: plant.spread: must be a table of [lo, hi] ranges")
    out = {}
    for key, rng in table.items():
        k = f"plant.spread.{key}"
        if key == "calibration":  # normal draws from a fit's values and covariance
            if not isinstance(rng, str):
                raise v.InputError(f"{where}: {k}: allowed: the path of a calibration.json")
            out[key] = rng
            continue
        if key not in ESTIMABLE:
            raise v.InputError(
                f"{where}: {k}: unknown key; allowed: {', '.join(ESTIMABLE)} (numeric parameters), "
                "calibration"
            )
        if not (isinstance(rng, list) and len(rng) == 2):
            raise v.InputError(f"{where}: {k}: allowed: [lo, hi], two numbers")
        lo, hi = (v.number(k, x, v.ANY, where) for x in rng)
        if not lo < hi:
            raise v.InputError(f"{where}: {k}: [{lo:g}, {hi:g}]; allowed: lo < hi")
        for x in (lo, hi):  # each end a valid plant, the error naming the range
            parameters_of({**params.to_dict(), key: x}, where, k, key)
        out[key] = (float(lo), float(hi))
    return out
