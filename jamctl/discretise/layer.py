"""The sheared layer as a semi-explicit DAE (Eqs. 2-4 with rho = 0), built from :mod:`jamctl.model`.

Dimensionless: stresses in units of ``sigma_n``, time ``t_hat = t sqrt(sigma_n/rho_s)/H``,
height ``y_hat = y/H`` in [-1, 1]. The layer is cut into N finite-volume cells (N = 1 is the
homogeneous model). With rho = 0, ``div sigma = 0`` makes ``sigma_xy = tau_b`` and
``sigma_yy = -sigma_n`` hold in every cell, so each cell has its own algebraic pressure and rate;
cells are coupled only by the orientational diffusion ``div(alpha D' grad A)`` (Eq. 2), with
zero-flux faces at y = +-H (Eq. 4).

Variables (one integration segment, scaled time ``sigma`` in [0, 1], ``t_hat = t0 + T sigma``):

* differential ``x = [a_1, ..., a_N]``: cell orientations (see ``model.REDUCTIONS``);
* quadrature ``q``: the overall strain increment ``int gamma_dot dt`` (signed, x direction),
  the mean of the cell rates. As a quadrature it stays out of the Newton matrix (as a state it
  would add a dense row, and the sparse LU would fill in: cost ~N^3 instead of ~N);
* algebraic ``z = [p_1, u_1, ..., p_N, u_N]``: pressure and excess friction of each cell,
  ``u = (mu - mu_s)/mu_1 = I^beta``, so the algebraic equations are linear in u and
  ``I = u^(1/beta)`` is evaluated with a guarded power (value and derivative 0 for u <= 0): no
  Jacobian is infinite or NaN at the jamming point ``u = 0`` (casadi issues 2856/2984), and past
  it (u < 0, beta > 1 reaches it in finite time) the rate is 0, not NaN;
* parameters ``P = [T, |tau_0|, |tau_1|, s, flow_1..N, lambda_1..N, psi_1..N, eta_1..N, mu_s,
  mu_1, H_over_d, alpha, coupling]``: the traction magnitude is linear over the segment, its
  sign ``s`` fixed; ``flow_i`` in {0, 1} marks flowing cells; the shape factors of Eq. (5) are
  evaluated once per cell from its r_g (``LayerDAE.constants``), not at every residual evaluation
  (three transcendental functions per cell). A jammed cell (``flow_i = 0``) has ``u_i = 0``,
  frozen orientation and no orientational flux through its faces (a rigid block).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache, cached_property

import casadi as ca
import numpy as np

from jamctl import buffers, diskcache
from jamctl.integrators import integrator, sundials_quiet
from jamctl.model import equations as model
from jamctl.model.columns import on_columns

N_GLOBAL = 5  # mu_s, mu_1, H_over_d, alpha, coupling


def inertia_from_excess(u, beta: float):
    """``I = u^(1/beta)`` for u > 0, else 0, with derivative 0 (not inf or NaN) at u <= 0."""
    if beta == 1.0:
        return ca.fmax(u, 0.0)
    pos = u > 0
    return ca.if_else(pos, ca.if_else(pos, u, 1.0) ** (1.0 / beta), 0.0)


@dataclass(frozen=True)
class LayerDAE:
    """The symbolic DAE of a layer of N cells and its CasADi integrator pieces."""

    cells: int
    reduction: str
    beta: float
    dae: dict  # {'x','z','p','ode','alg'} in scaled time
    rates: ca.Function  # (x, z, P, sigma) -> cell rates omega_i = d gamma_i / d t_hat (>= 0)
    #                     and tau_cr_i (Eq. 7, units of sigma_n), rows of N

    @cached_property
    def residual(self) -> ca.Function:
        """``(x, z, P, sigma) -> ode, alg, quad`` in scaled time (built on first use: the
        integrators take :attr:`dae` itself)."""
        d = self.dae
        return ca.Function(
            "residual", [d["x"], d["z"], d["p"], d["t"]], [d["ode"], d["alg"], d["quad"]],
            ["x", "z", "P", "sigma"], ["ode", "alg", "quad"],
        )  # fmt: skip

    @property
    def nx(self) -> int:
        return self.dae["x"].numel()

    @property
    def nz(self) -> int:
        return self.dae["z"].numel()

    def constants(
        self, rg, mu_s, mu_1, H_over_d, alpha, coupling, shape=model.DEFAULT_SHAPE
    ) -> np.ndarray:
        """The part of P fixed for a layer: Eq. (5) factors per cell (from the shape vector) and
        the global parameters; alpha carries the rate-magnitude factor (it multiplies D')."""
        rgs = ca.DM(np.broadcast_to(np.asarray(rg, float), self.cells))
        factors = model.shape_functions(rgs, [float(v) for v in shape])
        return np.concatenate(
            [
                *(np.array(f, float).ravel() for f in factors),
                [mu_s, mu_1, H_over_d, alpha * float(shape[-1]), 1.0 if coupling else 0.0],
            ]
        )

    def param_vector(
        self,
        T,
        tau0,
        tau1,
        s,
        flow,
        rg=None,
        mu_s=None,
        mu_1=None,
        H_over_d=None,
        alpha=None,
        coupling=None,
        constants=None,
    ) -> np.ndarray:
        """Assemble P (see module docstring); pass ``constants`` (from :meth:`constants`) instead
        of ``rg ... coupling`` to skip re-evaluating them."""
        if constants is None:
            constants = self.constants(rg, mu_s, mu_1, H_over_d, alpha, coupling)
        return np.concatenate([[T, tau0, tau1, s], np.broadcast_to(flow, self.cells), constants])


def cell_equations(
    a, p, u, tau_abs, s, flow, shape, mu_s, mu_1, H_over_d, coupling, reduction, beta
):
    """Local physics of one cell: rate omega, orientation rate (no diffusion), algebraic residuals.

    ``shape = (lambda, psi, eta)``, the Eq. (5) factors of the cell's r_g.
    Eq. (2) local part scaled by the rate, Eq. (6) ``p mu (1 - eta A_p) = |tau_b|`` and the normal
    condition ``p [1 + (2/3) eta mu s A_xy] = sigma_n`` (MODEL.md).
    """
    lam, psi, eta = shape
    I = inertia_from_excess(u, beta)
    mu = mu_s + mu_1 * u  # mu(I) = mu_s + mu_1 I^beta
    omega = flow * H_over_d * I * ca.sqrt(p)  # d gamma / d t_hat, >= 0
    A = model.to_matrix(a, reduction)
    L = model.simple_shear_gradient(s * omega)
    adot = model.from_matrix(model.orientation_rate(A, L, lam, psi, Dmag=omega), reduction)
    A_p = model.shear_ordering(a)
    A_xy = model.shear_alignment(a, reduction)
    shear = model.shear_resistance(p, mu, eta, A_p) - tau_abs
    alg_u = flow * shear + (1 - flow) * u
    alg_p = model.normal_stress(p, mu, eta, s, A_xy, coupling) - 1.0
    return omega, adot, ca.vertcat(alg_p, alg_u)


@cache
@diskcache.stored("cell")
def cell_function(reduction: str, beta: float) -> ca.Function:
    """One cell's local physics (:func:`cell_equations`) as an SX Function, built once and
    mapped over the cells of every layer: inputs ``a, p, u, tau_abs, s, flow, lambda, psi, eta,
    mu_s, mu_1, H_over_d, coupling``; outputs ``omega, adot, alg`` and the cell's ``tau_cr``
    (Eq. 7, for the jamming criterion; it does not enter the DAE)."""
    n = model.state_size(reduction)
    a = ca.SX.sym("a", n)
    p, u, tau, s, flow, lam, psi, eta, mu_s, mu_1, Hd, cpl = (
        ca.SX.sym(k)
        for k in ("p", "u", "tau", "s", "flow", "lam", "psi", "eta", "mu_s", "mu_1", "Hd", "cpl")
    )
    om, ad, al = cell_equations(
        a, p, u, tau, s, flow, (lam, psi, eta), mu_s, mu_1, Hd, cpl, reduction, beta
    )
    # common subexpressions of one cell evaluated once (99 -> 84 instructions); done here, on
    # one cell, not on the N-cell graph, where it cost 0.08 s at N = 256 for 3 % fewer
    tcr = model.critical_shear_eta(a, s, eta, mu_s, cpl, reduction)
    om, ad, al, tcr = ca.cse([om, ad, al, tcr])
    return ca.Function(
        "cell", [a, p, u, tau, s, flow, lam, psi, eta, mu_s, mu_1, Hd, cpl], [om, ad, al, tcr]
    )


@cache
def layer_dae(cells: int, reduction: str, beta: float) -> LayerDAE:
    """Build the N-cell DAE (N = 1: homogeneous) from one cell's function mapped over the cells
    (no Python loop per cell), plus the orientational flux between neighbours."""
    N, n = cells, model.state_size(reduction)
    x = ca.SX.sym("x", N * n)
    z = ca.SX.sym("z", 2 * N)
    P = ca.SX.sym("P", 4 + 4 * N + N_GLOBAL)
    T, tau0, tau1, s = P[0], P[1], P[2], P[3]
    flow = P[4 : 4 + N]
    lam, psi, eta = (P[4 + k * N : 4 + (k + 1) * N] for k in (1, 2, 3))
    mu_s, mu_1, H_over_d, alpha, coupling = (P[4 + 4 * N + k] for k in range(N_GLOBAL))
    sigma = ca.SX.sym("sigma")  # scaled time: traction is linear in it
    tau_abs = tau0 + (tau1 - tau0) * sigma

    Acells = ca.reshape(x, n, N)  # column i: cell i
    Z = ca.reshape(z, 2, N)  # rows p, u
    om, adot, alg, tcr = cell_function(reduction, float(beta)).map(N)(
        Acells, Z[0, :], Z[1, :], tau_abs, s, flow.T, lam.T, psi.T, eta.T,
        mu_s, mu_1, H_over_d, coupling,
    )  # fmt: skip
    # orientational diffusion div(alpha D' grad A), finite volumes on y_hat in [-1, 1];
    # alpha is in units of d^2, so alpha/H^2 = alpha (d/H)^2; zero flux at y = +-H (Eq. 4)
    dy = 2.0 / N
    kappa = alpha / H_over_d**2
    div = ca.SX.zeros(n, N)
    if N > 1:
        w = flow[:-1].T * flow[1:].T * 0.5 * (om[:-1] + om[1:])  # face rates (1 x N-1)
        flux = kappa * ca.repmat(w, n, 1) * (Acells[:, 1:] - Acells[:, :-1]) / dy
        zero = ca.SX.zeros(n, 1)
        div = (ca.horzcat(flux, zero) - ca.horzcat(zero, flux)) / dy
    ode = ca.vec(T * (adot + div))
    alg, quad = ca.vec(alg), T * s * ca.sum2(om) / N
    omegas = om.T
    # sigma enters only through the traction ramp: an explicit time variable
    dae = {"t": sigma, "x": x, "z": z, "p": P, "ode": ode, "alg": alg, "quad": quad}
    rates = ca.Function(
        "cell_rates", [x, z, P, sigma], [omegas, tcr.T], ["x", "z", "P", "sigma"],
        ["omega", "tau_cr"],
    )  # fmt: skip
    return LayerDAE(cells=N, reduction=reduction, beta=beta, dae=dae, rates=rates)


@cache
def mapped_rates(cells: int, reduction: str, beta: float, n: int) -> ca.Function:
    """:attr:`LayerDAE.rates` mapped over ``n`` output times (built once per layer shape): ``x``
    and ``z`` one column per time, ``P`` and ``sigma`` the same for all."""
    return layer_dae(cells, reduction, beta).rates.map(f"rates_{n}", "serial", n, [2, 3], [])


#: Layers with more cells than this use CasADi's sparse QR; smaller ones CSparse's LU.
QR_FROM_CELLS = 8


class SegmentIntegrator:
    """IDAS over one scaled segment sigma in [0, 1], called on NumPy arrays (:meth:`outputs`).

    The Newton systems of layers are solved by CasADi's sparse QR (``linear_solver = "qr"``),
    whose column ordering (AMD) keeps the factors banded. CSparse's LU on the natural ordering
    [x; z] fills in the orientation/pressure coupling (cost ~N^2.8: 0.20 s against 0.010 s per
    segment at N = 64); MUMPS avoids the fill but costs 3x more than QR at N = 64 to 1024
    (measured: 0.031 / 0.010 s at N = 64, 1.08 / 0.38 s at N = 1024).
    """

    def __init__(
        self, cells: int, reduction: str, beta: float, reltol: float, abstol: float, grid: int = 1
    ):
        L = layer_dae(cells, reduction, beta)
        self.grid = grid
        self.linear_solver = "qr" if cells > QR_FROM_CELLS else "csparse"
        # calc_ic off: the algebraic start (p, u) comes from the exact closed form of each cell
        # (the algebraic equations are local), so it is consistent; IDACalcIC's line search
        # fails near jamming for beta > 1, where d(alg)/du -> 0
        tout = 1.0 if grid == 1 else list(np.arange(1, grid + 1) / grid)
        self.F = integrator(
            "layer_segment", "idas", L.dae, tout, rtol=reltol, atol=abstol,
            max_num_steps=100000, linear_solver=self.linear_solver, calc_ic=False,
            quad_err_con=True,
        )  # fmt: skip

    def outputs(self, x0, z0, p) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One call on NumPy inputs, its outputs at the ``grid`` times written by IDAS into NumPy
        arrays (:mod:`jamctl.buffers`, no DM conversions): states ``(nx, grid)``, algebraic
        ``(nz, grid)`` and the strain increments ``(grid,)``. Raises RuntimeError as a call."""
        with sundials_quiet():  # a failure is raised, and reported by the simulator
            X, Z, Q = buffers.call(self.F, x0=x0, z0=z0, p=p)[:3]
        return X, Z, Q.ravel()

    def stats(self) -> dict | None:
        """IDAS statistics of this thread's last :meth:`outputs` (None before the first)."""
        return buffers.stats(self.F)


@cache
def segment_integrator(
    cells: int, reduction: str, beta: float, reltol: float, abstol: float, grid: int = 1
) -> SegmentIntegrator:
    """The (cached) :class:`SegmentIntegrator` of a layer; ``grid`` outputs per call."""
    return SegmentIntegrator(cells, reduction, beta, reltol, abstol, grid)


# --------------------------------------------------------------------------------------------
# closed forms for one cell (initial guesses, thresholds, test oracles)
# --------------------------------------------------------------------------------------------
@cache
def _closed_form_function(reduction: str, beta: float, cells: int = 1) -> ca.Function:
    """One cell's closed form (:func:`_closed_form_cell`), mapped over ``cells`` cells."""
    if cells > 1:
        return _closed_form_function(reduction, beta).map(cells)
    return _closed_form_cell(reduction, beta)


@diskcache.stored("closed_form_cell")
def _closed_form_cell(reduction: str, beta: float) -> ca.Function:
    """One cell's closed form as a CasADi Function.

    Inputs ``a, |tau_b|, s, rg, mu_s, mu_1, H_over_d, coupling, shape``; outputs the flowing ``p``,
    ``u``, ``omega`` (0 if ``u <= 0``), ``p_cr`` and the largest traction with a positive
    pressure, ``c/k`` (inf when ``k <= 0``).
    """
    a = ca.SX.sym("a", model.state_size(reduction))
    tau, s, rg, mu_s, mu_1, Hd, cpl = (
        ca.SX.sym(n) for n in ("tau", "s", "rg", "mu_s", "mu_1", "Hd", "cpl")
    )
    shape = ca.SX.sym("shape", model.SHAPE_SIZE)
    _, _, eta = model.shape_functions(rg, shape)
    A_xy = model.shear_alignment(a, reduction)
    p = model.flowing_pressure(tau, a, s, rg, cpl, reduction, shape)
    u = model.flowing_excess_friction(tau, p, a, rg, mu_s, mu_1, shape)
    omega = Hd * inertia_from_excess(u, beta) * ca.sqrt(ca.fmax(p, 0.0))
    k = (2.0 / 3.0) * eta * s * A_xy * cpl
    tau_max = ca.if_else(
        k > 0, (1.0 - eta * model.shear_ordering(a)) / ca.if_else(k > 0, k, 1.0), ca.inf
    )
    p_cr = model.critical_pressure(mu_s, eta, s, A_xy, cpl)
    return ca.Function(
        "closed_form_cell",
        [a, tau, s, rg, mu_s, mu_1, Hd, cpl, shape],
        [p, u, omega, p_cr, tau_max],
    )


def closed_form_cells(
    a, tau_abs, s, rg, mu_s, mu_1, beta, H_over_d, coupling, reduction, shape=model.DEFAULT_SHAPE
):
    """``(p, u, omega)`` arrays of N cells ``a`` (shape (N, n)) at tractions ``tau_abs`` (scalar
    or one per cell): flowing values, or ``(p_cr, 0, 0)`` where ``|tau_b| <= tau_cr``.

    From ``p mu c = |tau_b|``, ``p (1 + k mu) = 1`` (``c = 1 - eta A_p``,
    ``k = coupling (2/3) eta s A_xy``): ``p = 1 - k |tau_b|/c``, ``mu = |tau_b|/(c p)``.
    Raises :class:`~jamctl.strain.SolverError` if no positive pressure exists.
    """
    a = np.atleast_2d(np.asarray(a, float))
    N = a.shape[0]
    F = _closed_form_function(reduction, float(beta), N)
    tau = np.broadcast_to(np.asarray(tau_abs, float), N)
    out = buffers.call(
        F,
        a.T,
        tau,
        s,
        np.broadcast_to(np.asarray(rg, float), N),
        mu_s,
        mu_1,
        H_over_d,
        1.0 if coupling else 0.0,
        np.asarray(shape, float),
    )
    p, u, omega, p_cr, tau_max = (o.ravel() for o in out)
    if np.any(p <= 0):
        i = int(np.argmax(p <= 0))
        from jamctl.model.strain import SolverError

        raise SolverError(
            f"no positive pressure satisfies sigma_yy = -sigma_n at |tau_b|/sigma_n = "
            f"{tau[i]:.4g} with normal_stress_coupling (needs |tau_b| < (1 - eta A_p)/"
            f"((2/3) eta s A_xy) = {tau_max[i]:.4g} sigma_n); lower the traction or set "
            "normal_stress_coupling = false"
        )
    jammed = u <= 0
    return np.where(jammed, p_cr, p), np.where(jammed, 0.0, u), np.where(jammed, 0.0, omega)


def closed_form_cell(
    a, tau_abs, s, rg, mu_s, mu_1, beta, H_over_d, coupling, reduction, shape=model.DEFAULT_SHAPE
):
    """:func:`closed_form_cells` for one cell: floats ``(p, u, omega)``."""
    p, u, omega = closed_form_cells(
        a, tau_abs, s, rg, mu_s, mu_1, beta, H_over_d, coupling, reduction, shape
    )
    return float(p[0]), float(u[0]), float(omega[0])


@cache
@diskcache.stored("tau_cr_eta")
def _critical_shear_eta(reduction: str) -> ca.Function:
    """Eq. (7) ``tau_cr(a, s, eta, [mu_s, coupling])`` of one cell."""
    a = ca.SX.sym("a", model.state_size(reduction))
    s, eta, rest = ca.SX.sym("s"), ca.SX.sym("eta"), ca.SX.sym("rest", 2)
    tau = model.critical_shear_eta(a, s, eta, rest[0], rest[1], reduction)
    return ca.Function("tau_cr_eta", [a, s, eta, rest], [tau])


def critical_shear_cells(a, s, eta, mu_s, coupling, reduction) -> np.ndarray:
    """Eq. (7) ``tau_cr`` (units of sigma_n) of many cells at once: ``a`` of shape (M, n),
    ``s`` and ``eta`` (the Eq. 5 factor of each cell, as in :meth:`LayerDAE.constants`) scalars
    or one per row."""
    a = np.atleast_2d(np.asarray(a, float))
    M = a.shape[0]
    rows = [np.broadcast_to(np.asarray(v, float), M)[None, :] for v in (s, eta)]
    rest = np.array([float(mu_s), 1.0 if coupling else 0.0])
    return on_columns(_critical_shear_eta(reduction), M, a.T, *rows, rest)[0].ravel()
