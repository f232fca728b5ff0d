"""The two distribution functions a fit's statistics need: the Student-t quantile (confidence
intervals) and the chi-square survival function (the lack-of-fit test).

Written on the standard library (``math.lgamma``, ``statistics.NormalDist``) because importing
``scipy.special`` costs about 0.35 s (it loads the array-API layer, which loads ``numpy.f2py``
and ``numpy.testing``), a fifth of a whole ``jamctl.calibrate`` process on a Fig. 2-sized data
set. Both are tested against ``scipy.special.stdtrit`` and ``chdtrc`` to 1e-12 relative.
"""

from __future__ import annotations

import math
from statistics import NormalDist

_TINY = 1e-300
_EPS = 1e-16


def _beta_fraction(a: float, b: float, x: float) -> float:
    """The continued fraction of the regularised incomplete beta function (modified Lentz)."""
    c, d = 1.0, 1.0 - (a + b) * x / (a + 1.0)
    d = 1.0 / (d if abs(d) > _TINY else _TINY)
    h = d
    for m in range(1, 100000):
        for aa in (m * (b - m) * x / ((a - 1.0 + 2 * m) * (a + 2 * m)),
                   -(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 1.0 + 2 * m))):  # fmt: skip
            d = 1.0 + aa * d
            d = 1.0 / (d if abs(d) > _TINY else _TINY)
            c = 1.0 + aa / c
            c = c if abs(c) > _TINY else _TINY
            h *= d * c
        if abs(d * c - 1.0) < _EPS:
            return h
    raise ArithmeticError(f"incomplete beta: no convergence at a={a:g}, b={b:g}, x={x:g}")


def beta_regularised(a: float, b: float, x: float, y: float | None = None) -> float:
    """I_x(a, b), the regularised incomplete beta function, for a, b > 0 and x in [0, 1];
    ``y`` = 1 - x when the caller knows it more exactly than 1 - x rounds."""
    y = 1.0 - x if y is None else y
    if x <= 0.0:
        return 0.0
    if y <= 0.0:
        return 1.0
    front = math.exp(math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x)
                     + b * math.log(y))  # fmt: skip
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _beta_fraction(a, b, x) / a
    return 1.0 - front * _beta_fraction(b, a, y) / b


def t_tail(dof: float, t: float) -> float:
    """P(T > t) of Student's t with ``dof`` degrees of freedom, for t >= 0 (both arguments of
    the incomplete beta function formed without cancellation)."""
    tt = t * t
    return 0.5 * beta_regularised(0.5 * dof, 0.5, dof / (dof + tt), tt / (dof + tt))


def _cornish_fisher(dof: float, z: float) -> float:
    """The t quantile from the normal quantile z, four terms in 1/dof (Abramowitz and Stegun
    26.7.5): error below 1e-12 relative for dof >= 1e4 and |z| <= 6."""
    z2 = z * z
    g = (
        (z2 + 1) * z / 4,
        ((5 * z2 + 16) * z2 + 3) * z / 96,
        (((3 * z2 + 19) * z2 + 17) * z2 - 15) * z / 384,
        ((((79 * z2 + 776) * z2 + 1482) * z2 - 1920) * z2 - 945) * z / 92160,
    )
    return z + sum(gk / dof ** (k + 1) for k, gk in enumerate(g))


def t_quantile(dof: float, p: float) -> float:
    """The ``p`` quantile of Student's t with ``dof`` > 0 degrees of freedom (p in (0, 1)):
    exact for 1 and 2 degrees of freedom, the Cornish-Fisher expansion from 1e4, else Newton's
    method on the upper tail from that expansion (to 1e-12 relative)."""
    if not (0.0 < p < 1.0 and dof > 0):
        raise ValueError(f"t_quantile: needs dof > 0 and 0 < p < 1, got {dof}, {p}")
    if p < 0.5:
        return -t_quantile(dof, 1.0 - p)
    if p == 0.5:
        return 0.0
    if dof == 1:
        return 1.0 / math.tan(math.pi * (1.0 - p))
    if dof == 2:
        return (2 * p - 1) / math.sqrt(2 * p * (1 - p))
    t = _cornish_fisher(dof, NormalDist().inv_cdf(p))
    if dof >= 1e4:
        return t
    q = 1.0 - p
    log_c = math.lgamma(0.5 * (dof + 1)) - math.lgamma(0.5 * dof) - 0.5 * math.log(dof * math.pi)
    t = max(t, NormalDist().inv_cdf(p)) if dof >= 3 else t
    for _ in range(200):
        pdf = math.exp(log_c - 0.5 * (dof + 1) * math.log1p(t * t / dof))
        step = (t_tail(dof, t) - q) / pdf
        t = max(t + step, 0.5 * t)  # a step from far above the root stays positive
        if abs(step) <= 1e-12 * max(abs(t), 1.0):
            return t
    raise ArithmeticError(f"t_quantile: no convergence at dof={dof:g}, p={p:g}")


def chi2_survival(dof: float, x: float) -> float:
    """P(X > x) of a chi-square with ``dof`` > 0 degrees of freedom: the regularised upper
    incomplete gamma function Q(dof/2, x/2) (its series below a + 1, its continued fraction
    above)."""
    if x <= 0.0:
        return 1.0
    a, y = 0.5 * dof, 0.5 * x
    front = math.exp(-y + a * math.log(y) - math.lgamma(a))
    if y < a + 1.0:
        term = total = 1.0 / a
        n = a
        while abs(term) > abs(total) * _EPS:
            n += 1.0
            term *= y / n
            total += term
        return max(0.0, 1.0 - front * total)
    b = y + 1.0 - a
    c, d = 1.0 / _TINY, 1.0 / b
    h = d
    for i in range(1, 100000):
        an = -i * (i - a)
        b += 2.0
        d = an * d + b
        d = 1.0 / (d if abs(d) > _TINY else _TINY)
        c = b + an / c
        c = c if abs(c) > _TINY else _TINY
        h *= d * c
        if abs(d * c - 1.0) < _EPS:
            return front * h
    raise ArithmeticError(f"chi2_survival: no convergence at dof={dof:g}, x={x:g}")
