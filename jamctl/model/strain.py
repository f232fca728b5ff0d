"""Strain-space model of homogeneous shear: ``dA/dgamma = F(A, s)`` (rate-independent Eq. 2).

Every term of Eq. (2) is of degree one in the rate, so in a homogeneous layer the orientation is
a function of the accumulated strain alone. Steady states, the critical-shear curve
``tau_cr(gamma)`` (Eq. 7) and every quantity derived from it need no time integration and no
``mu(I)`` parameters (``mu_s`` enters only through the pressure coupling).

Parameters are CasADi inputs, so one set of compiled functions serves every grain shape.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache, cached_property, lru_cache

import casadi as ca
import numpy as np

from jamctl import buffers, diskcache
from jamctl.errors import SolverError
from jamctl.integrators import failing_as, integrator
from jamctl.model import equations as model
from jamctl.model.columns import on_columns

#: CVODES/Newton tolerances used for strain-space answers unless the caller asks otherwise.
DEFAULT_TOL = 1e-12
#: Length of the parameter vector q of the strain functions: rg, mu_s, coupling, the shape vector.
Q_SIZE = 3 + model.SHAPE_SIZE
#: Index of each named entry of q (scene keys and the shape vector's names; ``lam``, ``psi``,
#: ``eta``: the value of a factor given directly, whose weight is the entry before it).
Q_INDEX = {"rg": 0, "mu_s": 1, "normal_stress_coupling": 2,
           **{n: 3 + k for k, n in enumerate(model.SHAPE_VECTOR)}}  # fmt: skip
Q_INDEX.update(lam=Q_INDEX["lambda_v"], psi=Q_INDEX["psi_v"], eta=Q_INDEX["eta_v"])


class StrainFunctions:
    """Compiled CasADi functions of the strain-space model for one reduction, each built on first
    use (a run that needs only the rate and tau_cr does not pay for the derivatives of tau_cr).

    ``q = [rg, mu_s, coupling, *shape]`` is the parameter vector of every function (``shape``
    the Eq. 5 shape vector, ``model.SHAPE_VECTOR``; ``Q_SIZE`` entries in all). Every function
    takes ``(a, s, q)``.
    """

    def __init__(self, reduction: str):
        self.reduction = reduction
        self._a = ca.SX.sym("a", model.state_size(reduction))
        self._s = ca.SX.sym("s")
        self._q = ca.SX.sym("q", Q_SIZE)

    def __repr__(self) -> str:
        return f"StrainFunctions({self.reduction!r})"

    # ---- the symbolic pieces, shared by the functions ------------------------------------
    @cached_property
    def _F(self) -> ca.SX:
        """dA/dgamma (Eq. 2 in strain)."""
        q = self._q
        lam, psi, _ = model.shape_functions(q[0], q[3:])
        return model.orientation_rate_strain(self._a, self._s, lam, psi, self.reduction)

    @cached_property
    def _tau(self) -> ca.SX:
        """tau_cr (Eq. 7)."""
        q = self._q
        return model.critical_shear(self._a, self._s, q[0], q[1], q[2], self.reduction, q[3:])

    @cached_property
    def _g(self) -> ca.SX:
        return ca.dot(ca.gradient(self._tau, self._a), self._F)  # d tau_cr / d gamma

    @cached_property
    def _g2(self) -> ca.SX:
        return ca.dot(ca.gradient(self._g, self._a), self._F)  # d2 tau_cr / d gamma2

    @cached_property
    def _g3(self) -> ca.SX:
        return ca.dot(ca.gradient(self._g2, self._a), self._F)  # d3 tau_cr / d gamma3

    def _function(self, name: str, outputs: Callable[[], list], names: list[str]) -> ca.Function:
        """Function ``name`` of ``(a, s, q)``: from the disk cache, else built from the symbolic
        ``outputs()`` (:mod:`jamctl.diskcache`)."""
        args = [self._a, self._s, self._q]
        return diskcache.function(
            name, (self.reduction,),
            lambda: ca.Function(name, args, outputs(), ["a", "s", "q"], names),
        )  # fmt: skip

    # ---- the functions ---------------------------------------------------------------------
    @cached_property
    def rate(self) -> ca.Function:
        """(a, s, q) -> dA/dgamma."""
        return self._function("dA_dgamma", lambda: [self._F], ["F"])

    @cached_property
    def jac(self) -> ca.Function:
        """(a, s, q) -> dF/da."""
        return self._function("dF_da", lambda: [ca.jacobian(self._F, self._a)], ["J"])

    @cached_property
    def tau_cr(self) -> ca.Function:
        """(a, s, q) -> tau_cr (Eq. 7, units of sigma_n)."""
        return self._function("tau_cr", lambda: [self._tau], ["tau_cr"])

    @cached_property
    def slope(self) -> ca.Function:
        """(a, s, q) -> [dtau_cr/dgamma, d2tau_cr/dgamma2]."""
        return self._function("tau_cr_slope", lambda: [self._g, self._g2], ["g", "g2"])

    @cached_property
    def level_slope(self) -> ca.Function:
        """(a, s, q) -> dtau_cr/dgamma (for level crossings)."""
        return self._function("tau_cr_level_slope", lambda: [self._g], ["g"])

    @cached_property
    def derivs(self) -> ca.Function:
        """(a, s, q) -> [tau_cr, g, g2, g3]: d^k tau_cr / d gamma^k."""
        return self._function(
            "tau_cr_derivs", lambda: [ca.vertcat(self._tau, self._g, self._g2, self._g3)], ["d"]
        )

    @cached_property
    def grid_values(self) -> ca.Function:
        """(a, s, q) -> [tau_cr, g]: what a bracketing grid needs."""
        return self._function("tau_cr_grid", lambda: [ca.vertcat(self._tau, self._g)], ["d"])


@cache
def strain_functions(reduction: str = "planar") -> StrainFunctions:
    """The strain-space functions of ``reduction`` (one object per reduction, from
    :mod:`jamctl.model`)."""
    model.state_size(reduction)  # an unknown reduction is an error here, not on first use
    return StrainFunctions(reduction)


@cache
def by_rg(name: str, reduction: str = "planar") -> ca.Function:
    """The strain function ``name`` with q split as ``(a, s, rg, rest)``, ``rest = q[1:]``:
    shapes that differ only in r_g pass ``rest`` once (:func:`jamctl.model.columns.on_columns`).
    A matrix output (``jac``) is returned as its column-major vec."""
    fn = getattr(strain_functions(reduction), name)

    def build() -> ca.Function:
        a = ca.SX.sym("a", model.state_size(reduction))
        s, rg, rest = ca.SX.sym("s"), ca.SX.sym("rg"), ca.SX.sym("rest", Q_SIZE - 1)
        out = ca.vec(fn(a, s, ca.vertcat(rg, rest)))
        return ca.Function(f"{fn.name()}_rg", [a, s, rg, rest], [out])

    return diskcache.function(f"{fn.name()}_rg", (reduction,), build)


def on_shapes(name: str, a, s: float, rg, rest) -> np.ndarray:
    """Strain function ``name`` at states ``a`` (3, n) of shapes ``rg`` (n,) that share
    ``rest = q[1:]``: its output as an array (rows, n)."""
    a = np.asarray(a, float).reshape(3, -1)
    rg = np.asarray(rg, float).reshape(1, -1)
    return on_columns(by_rg(name), a.shape[1], a, float(s), rg, np.asarray(rest, float))[0]


#: Strain integrators: CVODES (Adams, error-controlled by ``tol``) or, for work-precision
#: studies, fixed-step ``rk`` (RK4) and ``collocation`` (Radau, order 5) with ``steps`` elements
#: per call of ``step`` and per grid interval of ``grid``.
METHODS = ("cvodes", "rk", "collocation")


def _adams_options(tol: float) -> dict:
    """CVODES options of every strain integrator: Adams with functional iteration (the strain
    ODE is non-stiff: at 1e-12 ~2.4x fewer steps than BDF), rtol ``tol``, atol ``tol/100``."""
    return {
        "rtol": tol,
        "atol": tol * 1e-2,
        "max_num_steps": 200000,
        "linear_multistep_method": "adams",
        "nonlinear_solver_iteration": "functional",
    }


@cache
def _integrators(reduction: str, tol: float, npts: int, method: str = "cvodes", steps: int = 0):
    """Integrators in scaled strain: ``da/dsigma = h F(a)``, sigma in [0, 1].

    ``step`` returns the state at strain ``h``; ``grid`` at ``h * k/npts``, k = 1..npts.
    """
    fn = strain_functions(reduction)
    n = model.state_size(reduction)
    a = ca.SX.sym("a", n)
    par = ca.SX.sym("par", 2 + Q_SIZE)  # [h, s, *q]
    ode = par[0] * fn.rate(a, par[1], par[2:])
    dae = {"x": a, "p": par, "ode": ode}
    out = list(np.arange(1, npts + 1) / npts)
    if method == "cvodes":
        opts = _adams_options(tol)
        step = integrator("strain_step", "cvodes", dae, 1.0, **opts)
        grid = integrator("strain_grid", "cvodes", dae, out, **opts)
    elif method in ("rk", "collocation"):
        extra = (
            {"interpolation_order": 3, "collocation_scheme": "radau"}
            if method == "collocation"
            else {}
        )
        step = integrator(
            "strain_step", method, dae, 1.0, number_of_finite_elements=max(1, steps), **extra
        )
        # number_of_finite_elements counts the whole horizon: steps per output interval
        grid = integrator(
            "strain_grid", method, dae, out, number_of_finite_elements=npts * max(1, steps),
            **extra,
        )  # fmt: skip
    else:
        raise ValueError(f"integrator {method!r}; allowed: {', '.join(METHODS)}")
    return step, grid


#: Smallest relative tolerance given to a stacked CVODES run (below it, round-off dominates).
STACKED_TOL_MIN = 1e-14


def _block_diagonal(block: ca.Sparsity, nz: ca.MX, n: int) -> ca.MX:
    """The block-diagonal matrix of ``n`` blocks of pattern ``block`` whose structural nonzeros,
    block after block, are ``nz``."""
    r, c = block.get_triplet()
    m1, m2 = block.size1(), block.size2()
    rows = (m1 * np.arange(n)[:, None] + np.asarray(r)[None, :]).ravel().tolist()
    cols = (m2 * np.arange(n)[:, None] + np.asarray(c)[None, :]).ravel().tolist()
    sp, mapping = ca.Sparsity.triplet(m1 * n, m2 * n, rows, cols, True)
    return ca.MX(sp, nz[np.argsort(np.asarray(mapping)).tolist()])


@cache
def _stacked_rate(n: int) -> ca.Function:
    """``h F(a, s)`` (planar, Eq. 2 in strain) of ``n`` shapes as one SX Function of
    ``x = vec(a_1..a_n)`` and ``p = vec([h_i, s_i, lambda_i, psi_i])``: the Eq. (5) factors
    enter as parameters, evaluated once per shape (:func:`_stacked_factors`), not at every
    right-hand side. Its ``custom_jacobian`` (in x and in p) is block-diagonal, one shape's
    blocks mapped over the shapes (built in ~1 ms, where CasADi's derivation on the n-shape
    graph took ~6 ms for 200 shapes; CVODES' functional iteration never evaluates it, but
    CasADi builds one)."""
    a, par = ca.SX.sym("a", 3), ca.SX.sym("par", 4)  # [h, s, lambda, psi]
    rate = par[0] * model.orientation_rate_strain(a, par[1], par[2], par[3], "planar")
    one = ca.Function("dA_dsigma", [a, par], [ca.cse(rate)])  # 61 -> 46 instructions
    x, p = ca.SX.sym("x", 3 * n), ca.SX.sym("p", 4 * n)
    ode = ca.vec(one.map(n)(ca.reshape(x, 3, n), ca.reshape(p, 4, n)))
    # the Jacobian blocks (3 x 3 in a, 3 x 4 in par) of one shape, mapped (never expanded)
    blocks = [ca.jacobian(rate, a), ca.jacobian(rate, par)]
    jac_one = ca.Function("dA_dsigma_jac", [a, par], [ca.vertcat(*b.nonzeros()) for b in blocks])
    xm, pm = ca.MX.sym("x", 3 * n), ca.MX.sym("p", 4 * n)
    vals = jac_one.map(n)(ca.reshape(xm, 3, n), ca.reshape(pm, 4, n))
    J = [_block_diagonal(b.sparsity(), ca.vec(v), n) for b, v in zip(blocks, vals)]
    seed = ca.MX.sym("out_ode", ca.Sparsity(3 * n, 1))
    jac = ca.Function(
        "jac_stacked_rate", [xm, pm, seed], J, ["x", "p", "out_ode"], ["jac_ode_x", "jac_ode_p"]
    )
    return ca.Function(
        "stacked_rate", [x, p], [ode], ["x", "p"], ["ode"],
        {"custom_jacobian": jac, "jac_penalty": 0, "enable_forward": False,
         "enable_reverse": False, "enable_fd": False, "never_inline": True},
    )  # fmt: skip


@cache
def _stacked_integrator(tol: float, npts: int, n: int) -> ca.Function:
    """CVODES (Adams) on ``n`` strain ODEs as one system (:func:`_stacked_rate`): ``x0`` and
    ``p`` as there; outputs at ``k/npts``."""
    x, p = ca.MX.sym("x", 3 * n), ca.MX.sym("p", 4 * n)
    out = list(np.arange(1, npts + 1) / npts)
    dae = {"x": x, "p": p, "ode": _stacked_rate(n)(x, p)}
    opts = _adams_options(max(tol / np.sqrt(n), STACKED_TOL_MIN))
    return integrator("strain_stacked", "cvodes", dae, out, **opts)


@cache
def _shape_factors() -> ca.Function:
    """``q -> (lambda, psi)`` (Eq. 5) of one shape, as the strain functions evaluate them."""
    q = ca.SX.sym("q", Q_SIZE)
    lam, psi, _ = model.shape_functions(q[0], q[3:])
    return ca.Function("lambda_psi", [q], [ca.vertcat(lam, psi)])


def _stacked_factors(q: np.ndarray) -> np.ndarray:
    """Eq. (5) ``(lambda, psi)`` (2, n) of the shapes ``q`` (Q_SIZE, n)."""
    return on_columns(_shape_factors(), q.shape[1], q)[0]


def stacked_grid(a0, par, tol: float, npts: int, columns: int | None = None) -> np.ndarray:
    """States of ``n`` shapes (columns of ``a0``, (3, n); ``par`` (2 + Q_SIZE, n) as
    :func:`_integrators`) at strains ``h_i k/npts``, k = 1..npts: array (3, n, npts).
    ``columns`` (>= n): integrate as a system of that many shapes, the extra ones at rest
    (h = 0, no error, no step-size limit), so that one integrator serves smaller problems.

    One CVODES run for all shapes instead of one per shape: 5x less time for 200 shapes (the
    steps and their overhead are shared; the Adams functional iteration needs no Jacobian).
    The weighted RMS error test then runs over 3n components, so a shape's own error norm may
    reach sqrt(n) times the tolerance; the relative tolerance is divided by sqrt(n) (not below
    STACKED_TOL_MIN), which keeps each shape's error test at least as strict as alone."""
    a0, par = np.asarray(a0, float), np.asarray(par, float)
    n = a0.shape[1]
    N = n if columns is None else int(columns)
    if N > n:
        rest = np.repeat(par[:, :1], N - n, axis=1)
        rest[0] = 0.0
        a0 = np.hstack([a0, np.repeat(a0[:, :1], N - n, axis=1)])
        par = np.hstack([par, rest])
    F = _stacked_integrator(float(tol), int(npts), N)
    p = np.vstack([par[:2], _stacked_factors(par[2:])])
    # e.g. a stiff draw (a huge psi) CVODES cannot step through
    with failing_as(f"strain path: cvodes could not integrate the grid of {n} shapes"):
        xf = buffers.call(F, x0=a0.ravel(order="F"), p=p.ravel(order="F"))[0]
    return xf.reshape(3, N, npts, order="F")[:, :n]


@cache
def probe_function(tol: float, method: str = "cvodes", steps: int = 0) -> ca.Function:
    """One call: integrate ``h`` from ``a`` and return ``[a(h); tau_cr, g, g2, g3]`` there."""
    step, _ = _integrators("planar", tol, 1, method, steps)
    fn = strain_functions("planar")
    a = ca.MX.sym("a", 3)
    par = ca.MX.sym("par", 2 + Q_SIZE)  # [h, s, *q]
    ah = step(x0=a, p=par)["xf"]
    return ca.Function("probe", [a, par], [ca.vertcat(ah, fn.derivs(ah, par[1], par[2:]))])


def _q(rg: float, mu_s: float, coupling: bool, shape=model.DEFAULT_SHAPE) -> list[float]:
    """The parameter vector q of the strain functions."""
    return [float(rg), float(mu_s), 1.0 if coupling else 0.0, *map(float, shape)]


def q_context(q) -> str:
    """The parameters of a q vector in words, for messages: ``rg=0.6, mu_s=100, eta=0.894,
    normal_stress_coupling=true``."""
    q = [float(x) for x in q]
    eta = model.shape_functions(q[0], q[3:])[2]
    return (
        f"rg={q[0]:g}, mu_s={q[1]:g}, eta={float(eta):.4g}, "
        f"normal_stress_coupling={'true' if q[2] else 'false'}"
    )


@cache
@diskcache.stored("steady_state")
def _steady_rootfinder(tol: float):
    """CasADi Newton root finder for ``F(a, s) = 0`` (planar), parameters ``[rg, s, *shape]``."""
    fn = strain_functions("planar")
    a = ca.SX.sym("a", 3)
    par = ca.SX.sym("par", 2 + model.SHAPE_SIZE)
    G = ca.Function("G", [a, par], [fn.rate(a, par[1], ca.vertcat(par[0], 0, 0, par[2:]))])
    return ca.rootfinder(
        "steady_state",
        "newton",
        G,
        # NaN/Inf in a Newton iterate (psi ~ 0: no steady state) is reported by the caller as
        # one line; CasADi's own warnings would add a line per evaluation
        {"abstol": tol, "abstolStep": tol, "max_iter": 60, "error_on_fail": False,
         "show_eval_warnings": False},
    )  # fmt: skip


def steady_state(
    rg: float,
    s: float = 1.0,
    guess=None,
    reduction: str = "planar",
    tol: float = DEFAULT_TOL,
    shape=model.DEFAULT_SHAPE,
) -> np.ndarray:
    """Steady orientation ``F(A, s) = 0`` by Newton continuation from the isotropic state.

    At lambda = 0 the steady state is exactly ``I/3``; rg is then raised in steps of at most 0.1
    (or, where ``shape`` gives lambda directly, lambda in as many steps), each CasADi Newton
    solve warm-started from the previous one. With ``guess`` (a nearby steady state, as in a
    sweep) a single solve is made. Returns ``[A_xx, A_yy, A_xy]`` (or the full 6-vector for
    ``reduction="full"``). Raises :class:`SolverError` if Newton fails.
    """
    shape = tuple(map(float, shape))
    if guess is None:
        a = _steady_cold(float(rg), float(s), tol, shape).copy()
        if reduction == "full":
            return np.array([a[0], a[1], 1 - a[0] - a[1], a[2], 0.0, 0.0])
        return a
    return _steady_solve(rg, s, guess, reduction, tol, shape)


@lru_cache(maxsize=4096)
def _steady_cold(rg: float, s: float, tol: float, shape: tuple) -> np.ndarray:
    """Cold-start steady state (continuation from isotropy), cached: it is asked for per case,
    per cell and per critical-shear solve with the same arguments."""
    return _steady_solve(rg, s, None, "planar", tol, shape)


def _steady_solve(rg, s, guess, reduction, tol, shape) -> np.ndarray:
    rf = _steady_rootfinder(tol)
    if guess is not None:
        g = np.asarray(guess, float)
        steps, a = [(float(rg), shape)], g[[0, 1, 2 if len(g) == 3 else 3]]
    else:
        nsteps = max(1, int(np.ceil(abs(rg) / 0.1)))
        a = np.array([1 / 3, 1 / 3, 0.0])
        if shape[5] == 0.0:  # lambda from Eq. (5): continuation in rg (lambda(0) = 0)
            steps = [(r, shape) for r in np.linspace(0.0, rg, nsteps + 1)[1:]]
        else:  # lambda given: continuation in lambda itself
            lam = shape[6]
            steps = [(float(rg), (*shape[:6], lam * th, *shape[7:]))
                     for th in np.linspace(0.0, 1.0, nsteps + 1)[1:]]  # fmt: skip
    for r, k in steps:
        a = np.array(rf(a, [r, s, *k])).ravel()
    fn = strain_functions("planar")
    res = np.max(np.abs(np.array(fn.rate(a, s, _q(rg, 0.0, False, shape))).ravel()))
    if not np.isfinite(res) or res > 1e3 * tol:
        raise SolverError(f"steady state: Newton did not converge at rg={rg} (residual {res:.2e})")
    if reduction == "full":
        return np.array([a[0], a[1], 1 - a[0] - a[1], a[2], 0.0, 0.0])
    return a


def stability(
    a_ss, rg: float, s: float = 1.0, reduction: str = "planar", shape=model.DEFAULT_SHAPE
) -> np.ndarray:
    """Eigenvalues of ``dF/dA`` at a steady state (per unit strain); stable if all Re < 0."""
    J = np.array(strain_functions(reduction).jac(a_ss, s, _q(rg, 0.0, False, shape)))
    return np.linalg.eigvals(J)


def critical_shear(
    a, s, rg, mu_s, coupling, reduction: str = "planar", shape=model.DEFAULT_SHAPE
) -> float:
    """Eq. (7) at a numeric state, units of sigma_n."""
    return float(strain_functions(reduction).tau_cr(a, s, _q(rg, mu_s, coupling, shape)))


def integrate(
    a0,
    s: float,
    gamma: float,
    rg: float,
    mu_s: float = 0.38,
    coupling: bool = True,
    reduction: str = "planar",
    tol: float = DEFAULT_TOL,
    method: str = "cvodes",
    steps: int = 0,
    shape=model.DEFAULT_SHAPE,
):
    """Orientation after a strain ``gamma >= 0`` sheared in direction ``s``. Raises
    :class:`SolverError` where the integrator fails (e.g. too many steps to a huge strain)."""
    if gamma == 0:
        return np.asarray(a0, float)
    step, _ = _integrators(reduction, tol, 64, method, steps)
    par = [gamma, s] + _q(rg, mu_s, coupling, shape)
    return _call_path(step, a0, par, method, gamma, rg).ravel()


def _call_path(fn, a0, par, method: str, gamma: float, rg: float) -> np.ndarray:
    """``fn(x0=a0, p=par)["xf"]``, an integrator failure (e.g. too many steps to a huge strain)
    raised as one-line :class:`SolverError`."""
    with failing_as(f"strain path: {method} could not integrate to gamma = {gamma:g} (rg={rg})"):
        return np.array(fn(x0=a0, p=par)["xf"])


def trajectory(
    a0,
    s: float,
    gamma_end: float,
    rg: float,
    mu_s: float = 0.38,
    coupling: bool = True,
    npts: int = 400,
    reduction: str = "planar",
    tol: float = DEFAULT_TOL,
    method: str = "cvodes",
    steps: int = 0,
    shape=model.DEFAULT_SHAPE,
):
    """States on the uniform strain grid ``gamma_end * k/npts``, k = 0..npts (rows)."""
    _, grid = _integrators(reduction, tol, npts, method, steps)
    par = [gamma_end, s] + _q(rg, mu_s, coupling, shape)
    xf = _call_path(grid, a0, par, method, gamma_end, rg).T
    gam = gamma_end * np.arange(npts + 1) / npts
    return gam, np.vstack([np.asarray(a0, float)[None, :], xf])
