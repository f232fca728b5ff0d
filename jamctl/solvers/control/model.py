"""The controller's and the estimator's model: the homogeneous planar cell of the protocols
(:func:`jamctl.solvers.protocol.problem.cell_expressions`, the one symbolic definition of Eqs. 2,
6, 7) with the strain as a fourth state and the estimated parameters as unknowns ``theta``.

States ``xi = [A_xx, A_yy, A_xy, gamma, theta...]``; one sample is ``RK4`` steps of the same
interval integrator as multiple shooting, the traction linear over it (sigma_n units)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from jamctl.solvers.protocol.problem import Problem, cell_expressions
from jamctl.solvers.protocol.transcription import _interval_integrator


@dataclass(frozen=True)
class ControlModel:
    """The homogeneous model of a control scene: ``base`` (the nominal protocol problem: shape,
    direction ``s``, ``tau_s`` that levels multiply), the names of the parameters estimated
    (``estimate``), what is measured and the RK4 steps per sample."""

    base: Problem
    estimate: tuple[str, ...] = ()
    measure: tuple[str, ...] = ("rate", "strain")
    steps: int = 4

    # ---- parameters -------------------------------------------------------------------------
    @cached_property
    def theta0(self) -> np.ndarray:
        """The model's values of the estimated parameters."""
        return np.array([self._value(n) for n in self.estimate], float)

    def _value(self, name: str) -> float:
        from jamctl.model.equations import SHAPE_CONSTANTS

        if name in SHAPE_CONSTANTS:
            return float(self.base.shape[list(SHAPE_CONSTANTS).index(name)])
        return float(getattr(self.base, name))

    def _parameters(self, theta):
        """The cell's parameters with the estimated ones replaced by ``theta`` entries."""
        from jamctl.model.equations import SHAPE_CONSTANTS

        b = self.base
        vals = {"rg": b.rg, "mu_s": b.mu_s, "mu_1": b.mu_1, "H_over_d": b.H_over_d}
        shape = list(b.shape)
        for i, name in enumerate(self.estimate):
            if name in SHAPE_CONSTANTS:
                shape[list(SHAPE_CONSTANTS).index(name)] = theta[i]
            else:
                vals[name] = theta[i]
        return vals, ca.vertcat(*shape)

    @property
    def n_theta(self) -> int:
        return len(self.estimate)

    @property
    def n_state(self) -> int:
        """Size of ``xi``: orientation (3), strain, estimated parameters."""
        return 4 + self.n_theta

    # ---- symbolic functions -----------------------------------------------------------------
    @cached_property
    def cell(self):
        """``(f(a, z, tau, theta), z0(a, tau, theta), tau_cr(a, theta))`` of the model."""
        a, z, tau = ca.SX.sym("a", 3), ca.SX.sym("z", 2), ca.SX.sym("tau")
        th = ca.SX.sym("theta", self.n_theta)
        vals, shape = self._parameters(th)
        b = self.base
        adot, alg, q, tcr, z0 = cell_expressions(a, z, tau, b.s, vals["rg"], shape, vals["mu_s"],
                                                 vals["mu_1"], vals["H_over_d"], b.coupling,
                                                 b.beta)  # fmt: skip
        return (
            ca.Function("f", [a, z, tau, th], [adot, alg, q]),
            ca.Function("z0", [a, tau, th], [z0]),
            ca.Function("tau_cr", [a, th], [tcr]),
        )

    @cached_property
    def interval(self) -> ca.Function:
        """One sample of the orientation: ``(x0 = a, p = [h, tau_0, tau_1, theta]) -> (xf = a,
        qf = [gamma, work, effort] over it)`` (RK4, as multiple shooting)."""
        f, z0f, _ = self.cell
        return _interval_integrator(f, z0f, "rk4", self.steps)

    @cached_property
    def tau_cr(self) -> ca.Function:
        """Eq. (7) ``(a, theta) -> tau_cr`` (sigma_n units)."""
        return self.cell[2]

    @cached_property
    def transition(self) -> ca.Function:
        """``(xi, u = [h, tau_0, tau_1]) -> (xi_next, d xi_next / d xi)``: one sample of the
        augmented state (parameters constant)."""
        xi, u = ca.SX.sym("xi", self.n_state), ca.SX.sym("u", 3)
        th = xi[4:]
        r = self.interval(x0=xi[:3], p=ca.vertcat(u, th))
        nxt = ca.vertcat(r["xf"], xi[3] + r["qf"][0], th)
        return ca.Function("transition", [xi, u], [nxt, ca.jacobian(nxt, xi)])

    @cached_property
    def output(self) -> ca.Function:
        """``(xi, tau) -> (y, dy/dxi)``: the measured quantities at traction ``tau`` (the
        overall shear rate of the flowing cell, the strain), in ``measure``'s order."""
        xi, tau = ca.SX.sym("xi", self.n_state), ca.SX.sym("tau")
        f, z0f, _ = self.cell
        a, th = xi[:3], xi[4:]
        rate = f(a, z0f(a, tau, th), tau, th)[2][0]
        y = ca.vertcat(*[{"rate": rate, "strain": xi[3]}[m] for m in self.measure])
        return ca.Function("output", [xi, tau], [y, ca.jacobian(y, xi)])

    @cached_property
    def log_tau_cr(self) -> ca.Function:
        """``xi -> d log tau_cr / d xi``: the margin's sensitivity (for the back-off)."""
        xi = ca.SX.sym("xi", self.n_state)
        g = ca.log(self.tau_cr(xi[:3], xi[4:]))
        return ca.Function("dlog_tau_cr", [xi], [ca.jacobian(g, xi)])

    # ---- numeric helpers --------------------------------------------------------------------
    def start(self) -> np.ndarray:
        """The model's state at the reversal: its steady orientation, strain 0, theta0."""
        return np.r_[self.base.a0, 0.0, self.theta0]

    def margin(self, xi, level: float) -> float:
        """``|tau_b|/tau_cr(A) - 1`` of the model at state ``xi`` and traction ``level``."""
        tcr = float(self.tau_cr(np.asarray(xi[:3]), np.asarray(xi[4:])))
        return level * self.base.tau_s / tcr - 1.0
