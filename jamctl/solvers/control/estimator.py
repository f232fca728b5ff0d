"""State estimators of the hidden orientation (and listed parameters) from the measured shear
rate and strain: an extended Kalman filter (the baseline) and a moving-horizon estimator whose
arrival cost comes from that filter's covariance.

Both see the plant only through its measurements and the traction applied; the state is
``xi = [A_xx, A_yy, A_xy, gamma, theta...]`` of :class:`.model.ControlModel`. Noise model: each
orientation component has a model error of sd ``process_noise`` per sample; a measurement has
relative sd ``max(noise, noise_floor)``; the start orientation has sd ``prior_sd`` (strain 0
exactly), estimated parameters a relative sd ``parameter_sd``.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from jamctl.buffers import call
from jamctl.io.control_settings import EstimatorSettings
from jamctl.solvers.control.model import ControlModel

#: The status of a window whose fit converged.
SOLVED = ("converged",)


def _admissible(xi: np.ndarray) -> np.ndarray:
    """The orientation part of ``xi`` kept an orientation tensor (filter updates can leave it):
    components in [0, 1], A_xx + A_yy <= 1, |A_xy| <= 1/2 and A_xy^2 <= A_xx A_yy."""
    xi = np.array(xi, float)
    xi[0:2] = np.clip(xi[0:2], 1e-9, 1.0)
    tot = xi[0] + xi[1]
    if tot > 1.0:
        xi[0:2] /= tot
    lim = np.sqrt(xi[0] * xi[1]) * (1 - 1e-9)
    xi[2] = np.clip(xi[2], -lim, lim)
    return xi


class FilterSteps:
    """The filter's steps as CasADi functions of the one model, built once per scene (and
    generated as C with the controller's code; ``options``), each one call per sample:

    - ``kalman(P, xi, u, y, rel_sd) -> (P+, xi+)``: one predict-update step (Joseph form) over a
      sample ``u = [h, tau_0, tau_1]`` (traction linear over it, sigma_n units) with ``y``
      measured at its end; a zero-length sample (h = 0) changes nothing;
    - ``covariance(P, X, U, Y, rel_sd) -> P``: such steps along given states ``X`` (one column
      per sample; the MHE's covariance along its smoothed estimates);
    - ``spread(xi, P, U) -> sd``: the sd of log tau_cr at each node of a plan, the covariance
      predicted along it without measurements (the controller's back-off).

    ``W``: the samples of the window, ``N``: of the horizon. Noise model as in the module
    docstring."""

    def __init__(self, cm: ControlModel, spec: EstimatorSettings, W: int, N: int,
                 options: dict | None = None):  # fmt: skip
        n, ny = cm.n_state, len(cm.measure)
        xi, P, u = ca.SX.sym("xi", n), ca.SX.sym("P", n, n), ca.SX.sym("u", 3)
        y, rel = ca.SX.sym("y", ny), ca.SX.sym("rel_sd")
        on = u[0] > 0
        nxt, F = cm.transition(xi, u)
        q0 = [spec.process_noise**2] * 3 + [0.0] + list((1e-4 * cm.theta0) ** 2)
        q0[3] = (spec.strain_noise * ca.fabs(nxt[3] - xi[3])) ** 2
        P_m = F @ P @ F.T + ca.diag(ca.vertcat(*q0))
        yhat, H = cm.output(nxt, u[2])
        R = ca.diag((rel * ca.fmax(ca.fabs(y), ca.fabs(yhat)) + 1e-12) ** 2)
        K = ca.solve(H @ P_m @ H.T + R, H @ P_m).T
        IKH = ca.DM.eye(n) - K @ H
        P_u = IKH @ P_m @ IKH.T + K @ R @ K.T
        step = ca.Function(
            "kalman",
            [P, xi, u, y, rel],
            [ca.if_else(on, P_u, P), ca.if_else(on, nxt + K @ (y - yhat), xi)],
        )
        g = cm.log_tau_cr(xi)
        sd = ca.sqrt(ca.fmax(g @ P @ g.T, 0))
        pred = ca.Function(
            "predict", [xi, P, u], [ca.if_else(on, nxt, xi), ca.if_else(on, P_m, P), sd]
        )
        opts = options or {}
        self.kalman = ca.Function("kalman_step", [P, xi, u, y, rel], step(P, xi, u, y, rel), opts)
        Pm, Xm, Um, Ym, rm = (ca.MX.sym(k, *s) for k, s in
                              [("P", (n, n)), ("X", (n, W)), ("U", (3, W)), ("Y", (ny, W)),
                               ("rel", (1, 1))])  # fmt: skip
        Pk = step.mapaccum("kalman_window", W)(Pm, Xm, Um, Ym, ca.repmat(rm, 1, W))[0]
        self.covariance = ca.Function("covariance", [Pm, Xm, Um, Ym, rm], [Pk[:, -n:]], opts)
        x0, P0, Un = ca.MX.sym("xi", n), ca.MX.sym("P", n, n), ca.MX.sym("U", 3, N)
        xN, PN, sds = pred.mapaccum("predict_plan", N, 2)(x0, P0, Un)
        last = pred(xN[:, -1], PN[:, -n:], ca.DM.zeros(3))[2]
        self.spread = ca.Function("spread", [x0, P0, Un], [ca.horzcat(sds, last)], opts)


class EKF:
    """Extended Kalman filter (predict with one sample of the model, update with the
    measurements at its end)."""

    kind = "ekf"

    def __init__(self, cm: ControlModel, spec: EstimatorSettings, noise: float, sample: float,
                 steps: FilterSteps):  # fmt: skip
        self.cm, self.spec, self.h, self.steps = cm, spec, sample, steps
        self.rel_sd = max(noise, spec.noise_floor)
        th = cm.theta0
        self.xi = cm.start()
        self.P = np.diag([spec.prior_sd**2] * 3 + [0.0] + list((spec.parameter_sd * th) ** 2))

    def measurement_sd(self, y, yhat) -> np.ndarray:
        """The sd assumed of each measurement (relative to its size)."""
        return self.rel_sd * np.maximum(np.abs(y), np.abs(yhat)) + 1e-12

    def kalman(self, xi, P, tau0: float, tau1: float, y: np.ndarray):
        """One predict-update step from ``(xi, P)``: the traction went linearly from ``tau0`` to
        ``tau1`` (sigma_n units) and ``y`` was measured at the sample's end. Returns the new
        ``(xi, P)``."""
        P, xi = call(self.steps.kalman, P, xi, [self.h, tau0, tau1], y, self.rel_sd)
        return _admissible(xi.ravel()), P

    def observe(self, tau0: float, tau1: float, y: np.ndarray) -> dict:
        """One sample (as :meth:`kalman`): the estimate and its statistics."""
        t0 = time.perf_counter()
        xi, P = self.kalman(self.xi, self.P, tau0, tau1, y)
        status = "ok"
        if np.isfinite(xi).all() and np.isfinite(P).all():
            self.xi, self.P = xi, P
        else:  # the linearisation broke down (e.g. a plant far faster than the model)
            status = "failed: the Kalman update was not finite; the previous estimate kept"
        return {"xi": self.xi.copy(), "P": self.P.copy(), "solve_s": time.perf_counter() - t0,
                "iterations": 0, "status": status}  # fmt: skip


class MHE:
    """Moving-horizon estimation over the last ``window`` samples: the state at the window's
    start and the model error on each sample, in least squares against the measurements and the
    arrival cost (the previous window's estimate there, weighted by the covariance of the
    filter step linearised along the MHE's own estimates). One parametric NLP of fixed size,
    built once; until the window fills, its tail is inactive. An EKF runs beside as the
    baseline (reported, never used)."""

    kind = "mhe"

    def __init__(self, cm: ControlModel, spec: EstimatorSettings, noise: float, sample: float,
                 steps: FilterSteps, problem: MHEProblem | None = None):  # fmt: skip
        self.cm, self.spec, self.h, self.W = cm, spec, sample, spec.window
        self.ekf = EKF(cm, spec, noise, sample, steps)  # the baseline, and the filter step
        self.P_start = [self.ekf.P.copy()]  # arrival-cost covariance at each window start
        self.taus: list[float] = []  # traction at every sample instant (sigma_n units)
        self.ys: list[np.ndarray] = []  # measurement at every sample (index 0: none)
        self.smoothed: list[np.ndarray] = [cm.start()]  # best estimate of xi at each sample
        self.nlp = problem or MHEProblem(cm, spec, sample)
        self.xi = cm.start()
        self.P = self.ekf.P.copy()

    def observe(self, tau0: float, tau1: float, y: np.ndarray) -> dict:
        """As :meth:`EKF.observe` (the EKF beside, stepped too, is the baseline reported)."""
        if not self.taus:
            self.taus.append(tau0)
            self.ys.append(np.zeros_like(y))
        self.taus.append(tau1)
        self.ys.append(np.asarray(y, float))
        ekf = self.ekf.observe(tau0, tau1, y)
        k = len(self.taus) - 1
        j0 = max(0, k - self.W)
        while len(self.P_start) <= j0:  # the window slid: one filter step along the estimates
            j = len(self.P_start)
            self.P_start.append(
                self.ekf.kalman(
                    self.smoothed[j - 1],
                    self.P_start[-1],
                    self.taus[j - 1],
                    self.taus[j],
                    self.ys[j],
                )[1]
            )
        weights = [np.zeros_like(y) if j == 0 else 1.0 / self.ekf.measurement_sd(self.ys[j],
                   self.ys[j]) for j in range(j0, k + 1)]  # fmt: skip
        traj, status, stats, wall = self.nlp.solve(
            self.smoothed[j0], self.P_start[j0], self.taus[j0:], self.ys[j0:], weights
        )
        if status not in SOLVED:  # no estimate from this window: the last one, one filter step on
            traj = self.smoothed[j0:k] + [self.ekf.kalman(self.xi, self.P, tau0, tau1, y)[0]]
        self.smoothed[j0:] = traj  # the window's smoothed estimates
        self.xi, self.P = traj[-1], self._covariance(j0, traj)
        return {"xi": self.xi.copy(), "P": self.P.copy(), "solve_s": wall,
                "iterations": int(stats.get("iter_count", -1)), "status": status,
                "ekf_xi": ekf["xi"] if ekf["status"] == "ok" else None}  # fmt: skip

    def _covariance(self, j0: int, traj: list) -> np.ndarray:
        """The covariance now: filter steps from the window's start along its estimates."""
        m, W, n = len(traj) - 1, self.W, self.cm.n_state
        X, U = np.zeros((n, W)), np.zeros((3, W))  # zero-length samples beyond the m active
        Y = np.zeros((len(self.cm.measure), W))
        for i in range(m):
            j = j0 + 1 + i
            X[:, i], Y[:, i] = traj[i], self.ys[j]
            U[:, i] = (self.h, self.taus[j - 1], self.taus[j])
        return call(self.ekf.steps.covariance, self.P_start[j0], X, U, Y, self.ekf.rel_sd)[0]


class MHEProblem:
    """The MHE's nonlinear least squares (built once per model and settings, re-solved every
    sample; ``options``: further CasADi function options, e.g. generated code).

    The unknowns ``v = [xi at the window's start, model errors w]`` (each error scaled by its
    sd: orientation; strain relative to its increment), so that every residual is of order one:
    the arrival cost ``P^-1/2 (xi_0 - xbar)``, the errors ``w`` and the weighted measurements
    ``(y_j - h(xi_j)) / sd_j``. Solved by Levenberg-Marquardt (MINPACK through
    ``scipy.optimize.leastsq``), and by ``least_squares``' bounded trust-region method ("trf")
    where that solution leaves the bounds;
    the residuals and their exact Jacobian are CasADi functions of the one model. The
    orientation's last constraint, A_xx + A_yy <= 1, is left to :func:`_admissible` (it is never
    near active in a shear flow, where A_zz > 0.1). Measured on the layered scene: 0.009 s per
    window ("trf" alone: 0.017 s) against IPOPT's 0.033 s (exact Hessian of the same window),
    the same estimates (A_p error equal to 1e-9)."""

    def __init__(self, cm: ControlModel, spec: EstimatorSettings, sample: float,
                 options: dict | None = None):  # fmt: skip
        self.cm, self.spec, self.h, self.W = cm, spec, sample, spec.window
        self._build(options or {})

    def _build(self, options: dict) -> None:
        cm, W, n = self.cm, self.W, self.cm.n_state
        ny = len(cm.measure)
        v = ca.SX.sym("v", n + 4 * W)
        xi0, w = v[:n], ca.reshape(v[n:], 4, W)
        xbar, Lp = ca.SX.sym("xbar", n), ca.SX.sym("Lp", n, n)  # prior, P^-1/2
        tau, h = ca.SX.sym("tau", W + 1), ca.SX.sym("h", W)
        Y, Wt = ca.SX.sym("y", ny, W + 1), ca.SX.sym("wt", ny, W + 1)  # Wt: 1/sd (0: none)
        sw, sg = self.spec.process_noise, self.spec.strain_noise
        states, res = [xi0], [Lp @ (xi0 - xbar), ca.vec(w)]
        for j in range(W + 1):
            res.append(Wt[:, j] * (Y[:, j] - cm.output(states[j], tau[j])[0]))
            if j < W:
                th = states[j][4:]
                r = cm.interval(x0=states[j][:3], p=ca.vertcat(h[j], tau[j], tau[j + 1], th))
                gain = h[j] / self.h  # an inactive (zero-length) sample has no error
                g_next = states[j][3] + r["qf"][0] * (1 + gain * sg * w[3, j])
                states.append(ca.vertcat(r["xf"] + gain * sw * w[:3, j], g_next, th))
        R, pars = ca.vertcat(*res), [xbar, Lp, tau, h, Y, Wt]
        self.residuals = ca.Function("mhe_residuals", [v, *pars], [R], options)
        self.jacobian = ca.Function("mhe_jacobian", [v, *pars], [ca.jacobian(R, v)], options)
        self.trajectory = ca.Function("mhe_states", [v, *pars], [ca.horzcat(*states)])
        lo, hi = np.full(n + 4 * W, -np.inf), np.full(n + 4 * W, np.inf)
        lo[0:2], hi[0:2] = 1e-6, 1.0
        lo[2], hi[2] = -0.5, 0.5
        for i, name in enumerate(cm.estimate):  # parameters keep their sign and size
            a, b = (-0.99, 0.99) if name == "rg" else (0.2 * cm.theta0[i], 5 * cm.theta0[i])
            lo[4 + i], hi[4 + i] = min(a, b), max(a, b)
        self.bounds = (lo, hi)

    def solve(self, xbar, P0, taus, ys, weights):
        """The window from its prior ``(xbar, P0)``, the tractions at its sample instants and
        the measurements with their weights (1/sd; 0: none): ``(estimates at the window's
        samples, status, stats, wall s)``; the status is in :data:`SOLVED` when the fit
        converged (a relative change of the chi-square, of the unknowns or of the gradient
        below 1e-10)."""
        from scipy.optimize import least_squares, leastsq

        W = self.W
        m = len(taus) - 1  # active samples
        ny = len(self.cm.measure)
        Y, Wt = np.zeros((ny, W + 1)), np.zeros((ny, W + 1))
        Y[:, : m + 1] = np.array(ys).T
        Wt[:, : m + 1] = np.array(weights).T
        tau = list(taus) + [taus[-1]] * (W - m)
        pars = [xbar, _inverse_sqrt(P0), tau, [self.h] * m + [0.0] * (W - m), Y, Wt]
        lo, hi = self.bounds
        v0 = np.clip(np.r_[xbar, np.zeros(4 * W)], lo + 1e-12, hi - 1e-12)
        t0 = time.perf_counter()
        fun = lambda v: call(self.residuals, v, *pars)[0].ravel()  # noqa: E731
        jac = lambda v: call(self.jacobian, v, *pars)[0]  # noqa: E731
        tol = {"ftol": 1e-10, "xtol": 1e-10, "gtol": 1e-10}
        # Levenberg-Marquardt (MINPACK's lmder, through its thin wrapper: least_squares' "lm"
        # runs the same iterations at 1 ms more per window) without the bounds, which are
        # rarely active; where its solution leaves them, the bounded trust-region fit
        v, _, info, message, ier = leastsq(fun, v0, Dfun=jac, full_output=True, maxfev=200,
                                           **tol)  # fmt: skip
        nfev = int(info["nfev"])
        ok = ier in (1, 2, 3, 4)
        if not (ok and np.all(v >= lo) and np.all(v <= hi)):
            fit = least_squares(fun, v0, jac=jac, bounds=(lo, hi), method="trf", max_nfev=100,
                                **tol)  # fmt: skip
            v, ok, message, nfev = fit.x, fit.status > 0, fit.message, nfev + int(fit.nfev)
        wall = time.perf_counter() - t0
        status = SOLVED[0] if ok else f"not converged: {message}"
        traj = []
        if status in SOLVED:
            S = call(self.trajectory, v, *pars)[0]
            traj = [_admissible(S[:, j]) for j in range(m + 1)]
        return traj, status, {"iter_count": nfev}, wall


class TrueState:
    """No estimation: the plant's true layer-mean state (a reference for the estimators)."""

    kind = "none"

    def __init__(self, cm: ControlModel):
        self.cm = cm
        self.P = np.zeros((cm.n_state, cm.n_state))

    def observe_truth(self, truth: dict) -> dict:
        xi = np.r_[truth["a"], truth["gamma"], self.cm.theta0]
        return {"xi": xi, "P": self.P, "solve_s": 0.0, "iterations": 0, "status": "true state"}


def _inverse_sqrt(P: np.ndarray) -> np.ndarray:
    """``P^-1/2`` of a covariance (its zero directions, e.g. the strain at the start, weighted
    as known to 1e-6)."""
    vals, vecs = np.linalg.eigh((P + P.T) / 2)
    vals = np.maximum(vals, 1e-12)
    return (vecs / np.sqrt(vals)) @ vecs.T


def make(cm: ControlModel, spec: EstimatorSettings, noise: float, sample: float,
         steps: FilterSteps, problem: MHEProblem | None = None):  # fmt: skip
    """The estimator a scene asks for (``steps``: the filter's functions and ``problem``: the
    MHE's NLP, built once)."""
    if spec.kind == "ekf":
        return EKF(cm, spec, noise, sample, steps)
    if spec.kind == "mhe":
        return MHE(cm, spec, noise, sample, steps, problem)
    return TrueState(cm)
