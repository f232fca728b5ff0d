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
        self.history = [self.P.copy()]  # P at every sample (the MHE's arrival costs)

    def Q(self, d_gamma: float) -> np.ndarray:
        """Covariance of the model error over a sample whose predicted strain increment is
        ``d_gamma`` (the strain's error relative to it)."""
        Q = self.Q0.copy()
        Q[3, 3] = (self.spec.strain_noise * abs(d_gamma)) ** 2
        return Q

    def predicted(self, tau0: float, tau1: float) -> np.ndarray:
        """The covariance one sample ahead under a traction from ``tau0`` to ``tau1``."""
        xi_m, F = self.cm.transition(self.xi, [self.h, tau0, tau1])
        F = np.array(F)
        return F @ self.P @ F.T + self.Q(float(xi_m[3]) - self.xi[3])

    def measurement_sd(self, y, yhat) -> np.ndarray:
        """The sd assumed of each measurement (relative to its size)."""
        return self.rel_sd * np.maximum(np.abs(y), np.abs(yhat)) + 1e-12

    def observe(self, tau0: float, tau1: float, y: np.ndarray) -> dict:
        """One sample: the traction went linearly from ``tau0`` to ``tau1`` (sigma_n units) and
        ``y`` was measured at its end. Returns the estimate and its statistics."""
        t0 = time.perf_counter()
        xi_m, F = self.cm.transition(self.xi, [self.h, tau0, tau1])
        xi_m, F = np.array(xi_m).ravel(), np.array(F)
        P_m = F @ self.P @ F.T + self.Q(xi_m[3] - self.xi[3])
        yhat, H = self.cm.output(xi_m, tau1)
        yhat, H = np.array(yhat).ravel(), np.array(H)
        R = np.diag(self.measurement_sd(y, yhat) ** 2)
        S = H @ P_m @ H.T + R
        K = np.linalg.solve(S, H @ P_m).T
        self.xi = _admissible(xi_m + K @ (y - yhat))
        IKH = np.eye(len(xi_m)) - K @ H
        self.P = IKH @ P_m @ IKH.T + K @ R @ K.T
        self.history.append(self.P.copy())
        return {"xi": self.xi.copy(), "P": self.P.copy(), "solve_s": time.perf_counter() - t0,
                "iterations": 0, "status": "ok"}  # fmt: skip


class MHE:
    """Moving-horizon estimation over the last ``window`` samples: the state at the window's
    start and the model error on each sample, in least squares against the measurements and the
    arrival cost (the previous window's estimate, weighted by the EKF covariance there). One
    parametric NLP of fixed size, built once; until the window fills, its tail is inactive."""

    kind = "mhe"

    def __init__(self, cm: ControlModel, spec: EstimatorSettings, noise: float, sample: float,
                 solver_options: dict | None = None):  # fmt: skip
        self.cm, self.spec, self.h, self.W = cm, spec, sample, spec.window
        self.ekf = EKF(cm, spec, noise, sample)  # covariance of the arrival cost; a baseline
        self.taus: list[float] = []  # traction at every sample instant (sigma_n units)
        self.ys: list[np.ndarray] = []  # measurement at every sample (index 0: none)
        self.smoothed: list[np.ndarray] = [cm.start()]  # best estimate of xi at each sample
        self._build(solver_options or {})
        self.xi = cm.start()
        self.P = self.ekf.P

    def _build(self, options: dict) -> None:
        cm, W, n = self.cm, self.W, self.cm.n_state
        ny = len(cm.measure)
        opti = ca.Opti()
        xi0 = opti.variable(n)
        w = opti.variable(4, W)  # model error of the orientation and the strain per sample
        self.p_xbar = opti.parameter(n)
        self.p_Lp = opti.parameter(n, n)  # P^-1/2 of the arrival cost
        self.p_tau = opti.parameter(W + 1)
        self.p_h = opti.parameter(W)
        self.p_y = opti.parameter(ny, W + 1)
        self.p_wt = opti.parameter(ny, W + 1)  # 1/sd of each measurement (0: none)
        qinv = 1.0 / max(self.spec.process_noise, 1e-12)
        states = [xi0]
        cost = ca.sumsqr(self.p_Lp @ (xi0 - self.p_xbar)) + qinv**2 * ca.sumsqr(w[:3, :])
        snoise = max(self.spec.strain_noise, 1e-12)
        for j in range(W + 1):
            y = cm.output(states[j], self.p_tau[j])[0]
            cost += ca.sumsqr(self.p_wt[:, j] * (self.p_y[:, j] - y))
            if j < W:
                th = states[j][4:]
                r = cm.interval(x0=states[j][:3], p=ca.vertcat(self.p_h[j], self.p_tau[j],
                                                                self.p_tau[j + 1], th))  # fmt: skip
                gain = self.p_h[j] / self.h  # an inactive (zero-length) sample has no error
                dg = r["qf"][0]  # the strain's error: relative to the predicted increment
                cost += ca.sumsqr(w[3, j]) / snoise**2
                states.append(ca.vertcat(r["xf"] + gain * w[:3, j],
                                         states[j][3] + dg * (1 + gain * w[3, j]), th))  # fmt: skip
        opti.minimize(cost)
        opti.subject_to(opti.bounded(1e-6, xi0[0:2], 1.0))
        opti.subject_to(xi0[0] + xi0[1] <= 1.0)
        opti.subject_to(opti.bounded(-0.5, xi0[2], 0.5))
        for i, name in enumerate(cm.estimate):  # parameters keep their sign and size
            lo, hi = (-0.99, 0.99) if name == "rg" else (0.2 * cm.theta0[i], 5 * cm.theta0[i])
            opti.subject_to(opti.bounded(min(lo, hi), xi0[4 + i], max(lo, hi)))
        from jamctl.solvers.control.controller import solver_options

        opti.solver("ipopt", solver_options(options))
        self.opti, self.v_xi0, self.v_w, self.states = opti, xi0, w, states

    def observe(self, tau0: float, tau1: float, y: np.ndarray) -> dict:
        """As :meth:`EKF.observe`; the EKF runs beside (its estimate is reported as a
        baseline, its covariance is the arrival cost's and the back-off's)."""
        if not self.taus:
            self.taus.append(tau0)
            self.ys.append(np.zeros_like(y))
        self.taus.append(tau1)
        self.ys.append(np.asarray(y, float))
        ekf = self.ekf.observe(tau0, tau1, y)
        k = len(self.taus) - 1
        j0 = max(0, k - self.W)
        m = k - j0  # active samples in the window
        opti, W = self.opti, self.W
        taus = self.taus[j0:] + [self.taus[-1]] * (W - m)
        ys = np.zeros((len(self.cm.measure), W + 1))
        wts = np.zeros_like(ys)
        for j in range(m + 1):
            if j0 + j == 0:
                continue  # no measurement at the reversal
            yj = self.ys[j0 + j]
            ys[:, j] = yj
            wts[:, j] = 1.0 / self.ekf.measurement_sd(yj, yj)
        xbar = self.smoothed[j0]
        P0 = self.ekf.history[j0]
        opti.set_value(self.p_xbar, xbar)
        opti.set_value(self.p_Lp, _inverse_sqrt(P0))
        opti.set_value(self.p_tau, taus)
        opti.set_value(self.p_h, [self.h] * m + [0.0] * (W - m))
        opti.set_value(self.p_y, ys)
        opti.set_value(self.p_wt, wts)
        opti.set_initial(self.v_xi0, xbar)
        opti.set_initial(self.v_w, np.zeros((4, W)))
        from jamctl.solvers.control.controller import solve_quietly

        sol, status, stats, wall = solve_quietly(opti)
        traj = [np.array(sol.value(s)).ravel() for s in self.states[: m + 1]]
        if status != "Solve_Succeeded":  # an estimate IPOPT could not find: keep the EKF's
            traj = [*traj[:-1], ekf["xi"]]
        for j, x in enumerate(traj):  # the window's smoothed estimates
            if j0 + j < len(self.smoothed):
                self.smoothed[j0 + j] = x
            else:
                self.smoothed.append(x)
        self.xi = _admissible(traj[-1])
        self.P = self.ekf.P
        return {"xi": self.xi.copy(), "P": self.P.copy(), "solve_s": wall,
                "iterations": int(stats.get("iter_count", -1)), "status": status,
                "ekf_xi": ekf["xi"]}  # fmt: skip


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
    as known to 1e-8)."""
    vals, vecs = np.linalg.eigh((P + P.T) / 2)
    vals = np.maximum(vals, 1e-16)
    return (vecs / np.sqrt(vals)) @ vecs.T


def make(cm: ControlModel, spec: EstimatorSettings, noise: float, sample: float):
    """The estimator a scene asks for."""
    if spec.kind == "ekf":
        return EKF(cm, spec, noise, sample)
    if spec.kind == "mhe":
        return MHE(cm, spec, noise, sample)
    return TrueState(cm)
