"""The Letter's constitutive model, written once, symbolically (CasADi SX).

Every solver in jamctl (time DAE, strain ODE, root finders, NLPs, export) builds on the
functions here. Conventions (binding, see ``shared/MODEL.md``):

* velocity gradient ``L_ij = dv_i/dx_j``; ``D = sym L``, ``W = skew L``;
* orientation evolution with the Jeffery/Jaumann sign ``W A - A W`` (grains align with the flow);
* ``D-bar`` scaled so that Eq. (6) holds, i.e. ``mu`` is the friction coefficient ``tau/p``;
* all stresses are in units of the normal traction ``sigma_n`` (so ``sigma_n = 1``).

Orientation states are stored as vectors, in one of two *reductions*:

* ``planar``: ``[A_xx, A_yy, A_xy]``, ``A_zz = 1 - A_xx - A_yy``, ``A_xz = A_yz = 0``
  (exact whenever the out-of-plane components vanish initially: they then stay zero);
* ``full``: ``[A_xx, A_yy, A_zz, A_xy, A_xz, A_yz]``, all six independent components, so that
  ``tr A = 1`` is carried by the equations, not imposed.
"""

from __future__ import annotations

import casadi as ca

REDUCTIONS = ("planar", "full")


# --------------------------------------------------------------------------------------------
# Eq. (5): shape functions
# --------------------------------------------------------------------------------------------
#: The constants of Eq. (5) as printed (the defaults), in the order of a shape vector.
SHAPE_CONSTANTS = {"lambda_k": 5.5, "psi_c": 0.85, "psi_k": 4.0, "eta_c": 0.746, "eta_k": 4.266}
#: The shape vector ``k`` every solver carries: the five constants, then for each of lambda,
#: psi, eta a weight w in {0, 1} and a value v (``w = 1``: the factor is v, overriding Eq. 5),
#: then the rate-magnitude factor c of the psi term (and the diffusion): 1 for the Letter's
#: ``D' = sqrt(2 D':D')``, 1/sqrt(2) for ``sqrt(D':D')``.
SHAPE_VECTOR = (*SHAPE_CONSTANTS, "lambda_w", "lambda_v", "psi_w", "psi_v", "eta_w", "eta_v",
                "rate_scale")  # fmt: skip
SHAPE_SIZE = len(SHAPE_VECTOR)
#: ``rate_magnitude`` conventions and their factor c.
RATE_MAGNITUDES = {"letter": 1.0, "frobenius": 2.0**-0.5}


def shape_vector(constants=None, overrides=None, rate_magnitude: str = "letter") -> list:
    """The shape vector (``SHAPE_VECTOR``) from Eq. (5) constants (missing: the printed ones),
    overrides ``{"lambda": v, "psi": v, "eta": v}`` (None or missing: Eq. 5) and a
    ``rate_magnitude`` convention."""
    c = {**SHAPE_CONSTANTS, **(constants or {})}
    o = overrides or {}
    k = [float(c[n]) for n in SHAPE_CONSTANTS]
    for name in ("lambda", "psi", "eta"):
        v = o.get(name)
        k += [0.0, 0.0] if v is None else [1.0, float(v)]
    return k + [RATE_MAGNITUDES[rate_magnitude]]


DEFAULT_SHAPE = tuple(shape_vector())


def shape_functions(rg, k=DEFAULT_SHAPE):
    """Eq. (5): ``(lambda, psi, eta)`` for aspect ratio ``rg = (l - d)/(l + d)`` in (-1, 1)::

        lambda = (2/pi) atan(lambda_k rg),  psi = psi_c exp(-psi_k rg^2),
        eta = eta_c atan(eta_k |rg|),

    with the constants, overrides and rate factor of the shape vector ``k`` (``SHAPE_VECTOR``;
    default: the Letter's printed constants). ``psi`` is returned times the rate factor c (it
    multiplies D' in Eq. 2). ``lambda`` (alignment) is odd in rg (oblate grains, rg < 0, have
    lambda < 0); ``psi`` and ``eta`` (uses ``|rg|``) are even. Works on floats and CasADi
    expressions; every factor is differentiable in every entry of ``k``. ``eta``'s derivative at
    rg = 0 is the zero subgradient (CasADi's ``fabs'(0) = sign(0) = 0``), never NaN.
    """
    lam = (2.0 / ca.pi) * ca.atan(k[0] * rg)
    psi = k[1] * ca.exp(-k[2] * rg**2)
    eta = k[3] * ca.atan(k[4] * ca.fabs(rg))
    lam = k[5] * k[6] + (1 - k[5]) * lam
    psi = k[7] * k[8] + (1 - k[7]) * psi
    eta = k[9] * k[10] + (1 - k[9]) * eta
    return lam, k[11] * psi, eta


# --------------------------------------------------------------------------------------------
# reductions of the orientation tensor
# --------------------------------------------------------------------------------------------
def state_size(reduction: str) -> int:
    """Number of orientation unknowns of a reduction (3 planar, 6 full)."""
    return {"planar": 3, "full": 6}[reduction]


def to_matrix(a, reduction: str):
    """Orientation vector -> symmetric 3x3 ``A`` (CasADi or numpy)."""
    if reduction == "planar":
        axx, ayy, axy = a[0], a[1], a[2]
        azz = 1 - axx - ayy
        axz = ayz = 0 * axx
    elif reduction == "full":
        axx, ayy, azz, axy, axz, ayz = (a[i] for i in range(6))
    else:
        raise ValueError(f"unknown reduction {reduction!r}; allowed: {REDUCTIONS}")
    return ca.vertcat(
        ca.horzcat(axx, axy, axz), ca.horzcat(axy, ayy, ayz), ca.horzcat(axz, ayz, azz)
    )


def from_matrix(A, reduction: str):
    """Symmetric 3x3 ``A`` -> orientation vector of the reduction."""
    if reduction == "planar":
        return ca.vertcat(A[0, 0], A[1, 1], A[0, 1])
    if reduction == "full":
        return ca.vertcat(A[0, 0], A[1, 1], A[2, 2], A[0, 1], A[0, 2], A[1, 2])
    raise ValueError(f"unknown reduction {reduction!r}; allowed: {REDUCTIONS}")


#: Components of each reduction's vector, as (row, column) of the symmetric A.
COMPONENTS = {
    "planar": ((0, 0), (1, 1), (0, 1)),
    "full": ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)),
}


def matrices(a, reduction: str):
    """NumPy :func:`to_matrix` over leading axes: vectors (..., n) -> tensors (..., 3, 3)
    (planar: ``A_zz = 1 - A_xx - A_yy``)."""
    import numpy as np

    a = np.asarray(a, float)
    A = np.zeros(a.shape[:-1] + (3, 3))
    for k, (i, j) in enumerate(COMPONENTS[reduction]):
        A[..., i, j] = A[..., j, i] = a[..., k]
    if reduction == "planar":
        A[..., 2, 2] = 1.0 - a[..., 0] - a[..., 1]
    return A


def vectors(A, reduction: str):
    """NumPy :func:`from_matrix` over leading axes: tensors (..., 3, 3) -> vectors (..., n)."""
    import numpy as np

    A = np.asarray(A, float)
    return np.stack([A[..., i, j] for i, j in COMPONENTS[reduction]], axis=-1)


def shear_ordering(a):
    """Eq. (6): shear ordering ``A_p = A_xx + A_yy`` (both reductions store these first)."""
    return a[0] + a[1]


def shear_alignment(a, reduction: str):
    """``A_xy`` of an orientation vector."""
    return a[2] if reduction == "planar" else a[3]


# --------------------------------------------------------------------------------------------
# kinematics helpers
# --------------------------------------------------------------------------------------------
def _safe_norm(sq):
    """``sqrt(sq)`` with value 0 *and derivative 0* at ``sq = 0``.

    ``sqrt`` has an infinite derivative at 0 (casadi issues 2856/2984). At a jammed point
    (``D = 0``) the rate magnitude is a cone, not differentiable; the zero subgradient is returned
    instead of NaN.
    """
    positive = sq > 0
    return ca.if_else(positive, ca.sqrt(ca.if_else(positive, sq, 1.0)), 0.0)


def rate_magnitude(D):
    """``|D| = sqrt(2 D:D)``; in simple shear this is ``|gamma_dot|`` (the Letter's D and D')."""
    return _safe_norm(2.0 * ca.sum1(ca.sum2(D * D)))


def simple_shear_gradient(gamma_dot):
    """Velocity gradient of simple shear ``v = v(y) i``: ``L = gamma_dot i (x) j``."""
    z = 0 * gamma_dot
    return ca.vertcat(ca.horzcat(z, gamma_dot, z), ca.horzcat(z, z, z), ca.horzcat(z, z, z))


# --------------------------------------------------------------------------------------------
# Eq. (2): orientation evolution (local part; the diffusion term lives in the layered DAE)
# --------------------------------------------------------------------------------------------
def orientation_rate(A, L, lam, psi, Dmag=None):
    """Eq. (2) without the diffusion term, Jeffery/Jaumann sign (MODEL.md)::

        A_dot = W A - A W + lam [A D + D A - 2 (A:D) A] - psi D' (A - I/3)

    ``A`` symmetric 3x3, ``L`` velocity gradient (1/time), result in 1/time. The flow is
    isochoric, so ``D' = D = sqrt(2 D:D)``; pass ``Dmag`` when it is known in closed form (e.g.
    ``|gamma_dot|`` from a non-negative rate variable) to keep the graph free of ``sqrt``.
    """
    D = 0.5 * (L + L.T)
    W = 0.5 * (L - L.T)
    if Dmag is None:
        Dmag = rate_magnitude(D)
    AD = ca.sum1(ca.sum2(A * D))
    return (
        W @ A - A @ W + lam * (A @ D + D @ A - 2.0 * AD * A) - psi * Dmag * (A - ca.DM.eye(3) / 3.0)
    )


def orientation_rate_strain(a, s, lam, psi, reduction: str):
    """Rate-independent form of Eq. (2) in homogeneous simple shear: ``dA/dgamma = F(A, s)``.

    ``gamma`` is the strain in the direction ``s = +-1`` of the applied traction (so it grows
    while the layer flows); ``A_dot = |gamma_dot| F(A, s)``.
    """
    A = to_matrix(a, reduction)
    L = simple_shear_gradient(s + 0 * a[0])
    return from_matrix(orientation_rate(A, L, lam, psi, Dmag=1.0), reduction)


# --------------------------------------------------------------------------------------------
# Eq. (1): stress, mu(I)
# --------------------------------------------------------------------------------------------
def friction(I, mu_s, mu_1, beta):
    """Inertia rheology ``mu(I) = mu_s + mu_1 I^beta`` (I >= 0).

    ``I^beta`` is guarded: value and derivative 0 at I = 0 (the true derivative is infinite
    there for beta < 1; casadi issues 2856/2984).
    """
    pos = I > 0
    return mu_s + mu_1 * ca.if_else(pos, ca.if_else(pos, I, 1.0) ** beta, 0.0)


def inertia_number(rate, p, d, rho_s):
    """``I = |D| d / sqrt(p / rho_s)`` (``|D| = |gamma_dot|`` in simple shear), SI units."""
    return rate * d / ca.sqrt(p / rho_s)


def stress(A, D, p, mu, eta):
    """Eq. (1): Cauchy stress (units of p), with ``D-bar = 2 D / |D|`` (MODEL.md scaling)::

        sigma = -p I + p mu [Dbar - eta (A Dbar + Dbar A - 2/3 (Dbar:A) I)]

    At ``D = 0`` (jammed) the direction is undefined; ``-p I`` is returned there (the stress of a
    rigid, jammed layer is indeterminate, bounded by Eq. 7).
    """
    n = rate_magnitude(D)
    flowing = n > 0
    Dbar = 2.0 * D / ca.if_else(flowing, n, 1.0)
    I3 = ca.DM.eye(3)
    DA = ca.sum1(ca.sum2(Dbar * A))
    dev = Dbar - eta * (A @ Dbar + Dbar @ A - (2.0 / 3.0) * DA * I3)
    return -p * I3 + p * mu * dev


# --------------------------------------------------------------------------------------------
# Eqs. (6), (7) and the normal-stress condition in simple shear
# --------------------------------------------------------------------------------------------
def shear_resistance(p, mu, eta, A_p):
    """Eq. (6): ``tau = |sigma_xy| = p mu (1 - eta A_p)``."""
    return p * mu * (1.0 - eta * A_p)


def normal_stress(p, mu, eta, s, A_xy, coupling):
    """``-sigma_yy = p [1 + coupling (2/3) eta mu s A_xy]`` in simple shear (MODEL.md).

    ``coupling`` is 1 (``normal_stress_coupling = true``) or 0 (``p = sigma_n``).
    """
    return p * (1.0 + coupling * (2.0 / 3.0) * eta * mu * s * A_xy)


def critical_pressure(mu_s, eta, s, A_xy, coupling):
    """Pressure at ``I -> 0`` from ``sigma_yy = -sigma_n`` (units of sigma_n)."""
    return 1.0 / (1.0 + coupling * (2.0 / 3.0) * eta * mu_s * s * A_xy)


def critical_shear(a, s, rg, mu_s, coupling, reduction: str, shape=DEFAULT_SHAPE):
    """Eq. (7): ``tau_cr = p_cr mu_s (1 - eta A_p)`` in units of sigma_n, eta from r_g (Eq. 5)."""
    _, _, eta = shape_functions(rg, shape)
    return critical_shear_eta(a, s, eta, mu_s, coupling, reduction)


def critical_shear_eta(a, s, eta, mu_s, coupling, reduction: str):
    """Eq. (7) given the factor eta of Eq. (5) (cells whose eta is already known)."""
    p_cr = critical_pressure(mu_s, eta, s, shear_alignment(a, reduction), coupling)
    return shear_resistance(p_cr, mu_s, eta, shear_ordering(a))


def flowing_pressure(tau_abs, a, s, rg, coupling, reduction: str, shape=DEFAULT_SHAPE):
    """Closed-form pressure of homogeneous flow at traction ``|tau_b|`` (units of sigma_n).

    From ``p mu c = |tau_b|`` and ``p (1 + k mu) = 1`` with ``c = 1 - eta A_p``,
    ``k = coupling (2/3) eta s A_xy``: ``p = 1 - k |tau_b| / c``. Used as an initial guess and a
    test oracle; the DAEs keep p as an algebraic variable.
    """
    _, _, eta = shape_functions(rg, shape)
    c = 1.0 - eta * shear_ordering(a)
    k = coupling * (2.0 / 3.0) * eta * s * shear_alignment(a, reduction)
    return 1.0 - k * tau_abs / c


def flowing_excess_friction(tau_abs, p, a, rg, mu_s, mu_1, shape=DEFAULT_SHAPE):
    """``u = (mu - mu_s)/mu_1`` of homogeneous flow at pressure p:
    ``mu = |tau_b|/(p (1 - eta A_p))`` (Eq. 6); u <= 0 means ``|tau_b| <= tau_cr`` (jammed)."""
    _, _, eta = shape_functions(rg, shape)
    return (tau_abs / (p * (1.0 - eta * shear_ordering(a))) - mu_s) / mu_1
