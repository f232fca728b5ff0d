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

from jamctl.io.control_settings import EstimatorSettings
from jamctl.solvers.control.model import ControlModel
from jamctl.solvers.protocol.transcription import run_ipopt

#: IPOPT statuses that give an estimate.
SOLVED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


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


class EKF:
    """Extended Kalman filter (predict with one sample of the model, update with the
    measurements at its end)."""

    kind = "ekf"

    def __init__(self, cm: ControlModel, spec: EstimatorSettings, noise: float, sample: float):
        self.cm, self.spec, self.h = cm, spec, sample
        self.rel_sd = max(noise, spec.noise_floor)
        th = cm.theta0
        self.xi = cm.start()
        self.P = np.diag([spec.prior_sd**2] * 3 + [0.0] + list((spec.parameter_sd * th) ** 2))
        self.Q0 = np.diag([spec.process_noise**2] * 3 + [0.0] + list((1e-4 * th) ** 2))

    def Q(self, d_gamma: float) -> np.ndarray:
        """Covariance of the model error over a sample whose predicted strain increment is
        ``d_gamma`` (the strain's error relative to it)."""
        Q = self.Q0.copy()
        Q[3, 3] = (self.spec.strain_noise * abs(d_gamma)) ** 2
        return Q

    def measurement_sd(self, y, yhat) -> np.ndarray:
        """The sd assumed of each measurement (relative to its size)."""
        return self.rel_sd * np.maximum(np.abs(y), np.abs(yhat)) + 1e-12

    def kalman(self, xi, P, tau0: float, tau1: float, y: np.ndarray):
        """One predict-update step from ``(xi, P)``: the traction went linearly from ``tau0`` to
        ``tau1`` (sigma_n units) and ``y`` was measured at the sample's end. Returns the new
        ``(xi, P)`` (Joseph form)."""
        xi_m, F = self.cm.transition(xi, [self.h, tau0, tau1])
        xi_m, F = np.array(xi_m).ravel(), np.array(F)
        P_m = F @ P @ F.T + self.Q(xi_m[3] - xi[3])
        yhat, H = self.cm.output(xi_m, tau1)
        yhat, H = np.array(yhat).ravel(), np.array(H)
        R = np.diag(self.measurement_sd(y, yhat) ** 2)
        K = np.linalg.solve(H @ P_m @ H.T + R, H @ P_m).T
        IKH = np.eye(len(xi_m)) - K @ H
        return _admissible(xi_m + K @ (y - yhat)), IKH @ P_m @ IKH.T + K @ R @ K.T

    def observe(self, tau0: float, tau1: float, y: np.ndarray) -> dict:
        """One sample (as :meth:`kalman`): the estimate and its statistics."""
        t0 = time.perf_counter()
        self.xi, self.P = self.kalman(self.xi, self.P, tau0, tau1, y)
        return {"xi": self.xi.copy(), "P": self.P.copy(), "solve_s": time.perf_counter() - t0,
                "iterations": 0, "status": "ok"}  # fmt: skip


class MHE:
    """Moving-horizon estimation over the last ``window`` samples: the state at the window's
    start and the model error on each sample, in least squares against the measurements and the
    arrival cost (the previous window's estimate there, weighted by the covariance of the
    filter step linearised along the MHE's own estimates). One parametric NLP of fixed size,
    built once; until the window fills, its tail is inactive. An EKF runs beside as the
    baseline (reported, never used)."""

    kind = "mhe"

    def __init__(self, cm: ControlModel, spec: EstimatorSettings, noise: float, sample: float,
                 problem: MHEProblem | None = None):  # fmt: skip
        self.cm, self.spec, self.h, self.W = cm, spec, sample, spec.window
        self.ekf = EKF(cm, spec, noise, sample)  # the baseline, and the filter step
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
        P = self.P_start[j0]  # the covariance now: filter steps along them
        for j in range(j0 + 1, k + 1):
            P = self.ekf.kalman(traj[j - 1 - j0], P, self.taus[j - 1], self.taus[j], self.ys[j])[1]
        self.xi, self.P = traj[-1], P
        return {"xi": self.xi.copy(), "P": self.P.copy(), "solve_s": wall,
                "iterations": int(stats.get("iter_count", -1)), "status": status,
                "ekf_xi": ekf["xi"]}  # fmt: skip


class MHEProblem:
    """The MHE's parametric NLP (built once per model and settings, re-solved every sample;
    ``options``: further solver options, e.g. generated code)."""

    def __init__(self, cm: ControlModel, spec: EstimatorSettings, sample: float,
                 options: dict | None = None):  # fmt: skip
        self.cm, self.spec, self.h, self.W = cm, spec, sample, spec.window
        self._build(options or {})

    def _build(self, options: dict) -> None:
        cm, W, n = self.cm, self.W, self.cm.n_state
        ny = len(cm.measure)
        opti = ca.Opti()
        xi0 = opti.variable(n)
        # model errors per sample, scaled by their sd (orientation; strain relative to its
        # increment): the variables and their cost are of order one
        w = opti.variable(4, W)
        self.p_xbar = opti.parameter(n)
        self.p_Lp = opti.parameter(n, n)  # P^-1/2 of the arrival cost
        self.p_tau = opti.parameter(W + 1)
        self.p_h = opti.parameter(W)
        self.p_y = opti.parameter(ny, W + 1)
        self.p_wt = opti.parameter(ny, W + 1)  # 1/sd of each measurement (0: none)
        sw = self.spec.process_noise
        states = [xi0]
        cost = ca.sumsqr(self.p_Lp @ (xi0 - self.p_xbar)) + ca.sumsqr(w)
        sg = self.spec.strain_noise
        for j in range(W + 1):
            y = cm.output(states[j], self.p_tau[j])[0]
            cost += ca.sumsqr(self.p_wt[:, j] * (self.p_y[:, j] - y))
            if j < W:
                th = states[j][4:]
                r = cm.interval(x0=states[j][:3], p=ca.vertcat(self.p_h[j], self.p_tau[j],
                                                                self.p_tau[j + 1], th))  # fmt: skip
                gain = self.p_h[j] / self.h  # an inactive (zero-length) sample has no error
                dg = r["qf"][0]  # the strain's error: relative to the predicted increment
                g_next = states[j][3] + dg * (1 + gain * sg * w[3, j])
                states.append(ca.vertcat(r["xf"] + gain * sw * w[:3, j], g_next, th))
        opti.minimize(cost)
        opti.subject_to(opti.bounded(1e-6, xi0[0:2], 1.0))
        opti.subject_to(xi0[0] + xi0[1] <= 1.0)
        opti.subject_to(opti.bounded(-0.5, xi0[2], 0.5))
        for i, name in enumerate(cm.estimate):  # parameters keep their sign and size
            lo, hi = (-0.99, 0.99) if name == "rg" else (0.2 * cm.theta0[i], 5 * cm.theta0[i])
            opti.subject_to(opti.bounded(min(lo, hi), xi0[4 + i], max(lo, hi)))
        from jamctl.solvers.control.controller import solver_options

        # the cost is a chi-square (weights 1/sd^2, up to 1e12 on noise-free data), so IPOPT's
        # tolerance is met on it scaled by 1e-6: the estimate is then converged to a chi-square
        # change of ~1e-2, far below its statistical resolution of 1. Unscaled, noise-free fits
        # stalled at a dual infeasibility of 1e-5 with the estimate already at 1e-9 (measured:
        # 14 of 20 windows Maximum_Iterations_Exceeded; scaled, 20 of 20 in 6-32 iterations)
        opti.solver("ipopt", solver_options({"ipopt.obj_scaling_factor": 1e-6, **options}))
        self.opti, self.v_xi0, self.v_w, self.states = opti, xi0, w, states

    def solve(self, xbar, P0, taus, ys, weights):
        """The window from its prior ``(xbar, P0)``, the tractions at its sample instants and
        the measurements with their weights (1/sd; 0: none): ``(estimates at the window's
        samples, status, stats, wall s)``."""
        opti, W = self.opti, self.W
        m = len(taus) - 1  # active samples
        ny = len(self.cm.measure)
        Y, Wt = np.zeros((ny, W + 1)), np.zeros((ny, W + 1))
        Y[:, : m + 1] = np.array(ys).T
        Wt[:, : m + 1] = np.array(weights).T
        opti.set_value(self.p_xbar, xbar)
        opti.set_value(self.p_Lp, _inverse_sqrt(P0))
        opti.set_value(self.p_tau, list(taus) + [taus[-1]] * (W - m))
        opti.set_value(self.p_h, [self.h] * m + [0.0] * (W - m))
        opti.set_value(self.p_y, Y)
        opti.set_value(self.p_wt, Wt)
        opti.set_initial(self.v_xi0, xbar)
        opti.set_initial(self.v_w, np.zeros((4, W)))
        sol, status, stats, wall = run_ipopt(opti)
        traj = []
        if status in SOLVED:
            traj = [_admissible(np.array(sol.value(s)).ravel()) for s in self.states[: m + 1]]
        return traj, status, stats, wall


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
         problem: MHEProblem | None = None):  # fmt: skip
    """The estimator a scene asks for (``problem``: the MHE's NLP, built once)."""
    if spec.kind == "ekf":
        return EKF(cm, spec, noise, sample)
    if spec.kind == "mhe":
        return MHE(cm, spec, noise, sample, problem)
    return TrueState(cm)
