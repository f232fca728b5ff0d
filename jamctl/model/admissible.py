"""The model's physically admissible set, defined once; every path that takes parameters or
computes a state checks against it.

**Parameters** (checked where they enter: scene files, ``--set``, API keywords, calibration
bounds, uncertainty draws, robust spreads; a failure is an :class:`InputError`, exit 2). For every
shape r_g a job uses, the factors of Eq. (5) must satisfy

* ``-1 <= lambda <= 1``: the tumbling parameter of Eq. (2) (Jeffery: ``|lambda| < 1`` for any
  finite aspect ratio; the printed form ``(2/pi) atan(lambda_k r_g)`` always is);
* ``psi >= 0``: relaxation *towards* isotropy (``psi < 0`` would drive A out of the set of
  orientation tensors);
* ``0 <= eta < 1``: then ``1 - eta A_p > 0`` for every orientation tensor (``A_p <= 1``), so the
  shear resistance of Eq. (6) and the critical shear of Eq. (7) are positive at positive pressure.

**States** (checked along every computed path; a failure is an :class:`InadmissibleError`,
exit 3): the pressure that holds ``sigma_yy = -sigma_n`` is positive, ``p > 0``, and
``tau_cr > 0``. With ``normal_stress_coupling`` the pressure at jamming is
``p_cr = 1/(1 + (2/3) eta mu_s s A_xy)``, which has no positive value once
``(2/3) eta mu_s s A_xy <= -1``: a large mu_s (e.g. 100) leaves the set right after a reversal.
Given ``eta < 1``, ``tau_cr > 0`` holds exactly where ``p_cr > 0``, so one sign test of tau_cr
checks both.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from jamctl.errors import InadmissibleError, InputError

#: The admissible range of each Eq. (5) factor: (low, high, high is open), in words.
FACTORS = {
    "lambda": (-1.0, 1.0, False, "-1 <= lambda <= 1"),
    "psi": (0.0, np.inf, False, "psi >= 0"),
    "eta": (0.0, 1.0, True, "0 <= eta < 1"),
}
#: How each factor is built from the scene keys (for the messages): its Eq. (5) form, the
#: constants in it, and the key that gives it directly.
FORMULAS = {
    "lambda": ("(2/pi) atan(lambda_k r_g)", ("lambda_k",), "lam"),
    "psi": ("psi_c exp(-psi_k r_g^2)", ("psi_c", "psi_k"), "psi"),
    "eta": ("eta_c atan(eta_k |r_g|)", ("eta_c", "eta_k"), "eta"),
}


def factors(rg: float, shape: Sequence[float]) -> dict[str, float]:
    """Eq. (5) factors ``{lambda, psi, eta}`` of shape ``rg`` under the shape vector ``shape``
    (``model.SHAPE_VECTOR``); psi without the rate-magnitude factor."""
    from jamctl.model.equations import shape_functions

    lam, psi, eta = shape_functions(float(rg), tuple(map(float, shape)))
    return {"lambda": float(lam), "psi": float(psi) / float(shape[11]), "eta": float(eta)}


def violation(rg: float, shape: Sequence[float]) -> str | None:
    """None if shape ``rg`` is admissible under ``shape``, else what is wrong, in words."""
    from jamctl.model.equations import SHAPE_VECTOR

    k = dict(zip(SHAPE_VECTOR, map(float, shape)))
    for name, value in factors(rg, shape).items():
        lo, hi, hi_open, words = FACTORS[name]
        if lo <= value and (value < hi if hi_open else value <= hi):
            continue
        formula, consts, direct = FORMULAS[name]
        if k[f"{name}_w"]:
            source = f"{direct} = {value:g} given directly"
        else:
            given = ", ".join(f"{c} = {k[c]:g}" for c in consts)
            source = f"Eq. (5) {name} = {formula} at r_g = {rg:g} with {given}"
        return f"{name} = {value:.6g} ({source}); admissible: {words}"
    return None


def check_shapes(rgs: Iterable[float], shape: Sequence[float], where: str) -> None:
    """Raise :class:`InputError` (one line, naming ``where``) unless every shape of ``rgs`` is
    admissible under the shape vector ``shape``."""
    for rg in rgs:
        why = violation(rg, shape)
        if why:
            raise InputError(f"{where}: {why}")


def check_range(rg_lo: float, rg_hi: float, shape: Sequence[float], where: str) -> None:
    """:func:`check_shapes` over an interval of r_g: each factor of Eq. (5) is monotone in r_g
    or ``|r_g|`` (the constants are non-negative), so the ends and r_g = 0 (inside) suffice."""
    inside = [0.0] if rg_lo < 0.0 < rg_hi else []
    check_shapes([rg_lo, rg_hi, *inside], shape, where)


def check_critical_shear(tau_cr, what: str, context: str, gamma=None) -> None:
    """Raise :class:`InadmissibleError` unless every ``tau_cr`` (Eq. 7, units of sigma_n) is
    finite and positive (``p_cr > 0``; see the module doc). ``gamma``: the strains of the
    values, for the message; ``context``: the parameters, e.g. ``rg=0.6, mu_s=100``."""
    tau = np.atleast_1d(np.asarray(tau_cr, float))
    bad = ~(np.isfinite(tau) & (tau > 0))
    if not bad.any():
        return
    i = int(np.argmax(bad))
    at = "" if gamma is None else f" at gamma = {np.atleast_1d(gamma)[i]:.4g}"
    raise InadmissibleError(
        f"{what}: tau_cr = {tau[i]:.4g} sigma_n{at} ({context}): the pressure that holds "
        "sigma_yy = -sigma_n is not positive there (Eq. 7 with the normal-stress coupling); "
        "admissible: p > 0 and tau_cr > 0 along the path (a smaller mu_s or eta, or "
        "normal_stress_coupling = false)"
    )
