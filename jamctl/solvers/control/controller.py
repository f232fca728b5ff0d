"""The nonlinear model-predictive controller: at every sample, the protocol OCP over the next
``horizon`` samples from the current estimate, by multiple shooting (the same RK4 interval and
the same margin of Eq. 7 as the open-loop designs), warm-started from the previous solution.

Problem at sample k (levels ``L`` in units of the model's tau_cr^s, times t_hat):

    minimise   sum of the objective over the horizon + w_progress * shortfall
    subject to A from the estimate, the model over each sample,
               level_min <= L_j <= level_max, |L_j+1 - L_j| <= rate_max h_j,
               L_0 = the level applied now (free at the reversal),
               |tau_b| >= (1 + margin + back-off) tau_cr(A_j) at the nodes,
               gamma over the horizon + shortfall >= the strain still needed,
               shortfall >= 0.

The strain still needed is what the open-loop plan has reached at the horizon's end (or the
goal, once the horizon reaches ``final_time``); the horizon shrinks at ``final_time`` (samples
beyond it have zero length). One parametric NLP of fixed size is built once.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from jamctl.io.control_settings import ControlSettings
from jamctl.solvers.control.model import ControlModel
from jamctl.solvers.protocol.transcription import IPOPT_OPTIONS, run_ipopt, shoot


def solver_options(extra: dict | None = None) -> dict:
    """IPOPT's options of the controller and the estimator: the protocol designs' (simple
    bounds as variable bounds, quiet), a small initial barrier parameter, and ``extra`` (e.g.
    code generation). Both NLPs start next to their solution (the previous plan shifted, the
    previous window's estimate): IPOPT's default mu_init = 0.1 first pushes such a start into
    the interior. Measured on the mismatch scene: median iterations 14 -> 8 (controller) and
    17 -> 5 (estimator) with mu_init = 1e-4, the same moves (work equal to 1e-8)."""
    return {**IPOPT_OPTIONS, "ipopt.max_iter": 500, "ipopt.mu_init": 1e-4, **(extra or {})}


class NMPC:
    """The controller of one control scene (its model ``cm`` and ``[control]`` settings)."""

    def __init__(self, cm: ControlModel, spec: ControlSettings, solver: dict | None = None):
        self.cm, self.spec, self.N = cm, spec, spec.horizon
        self._build(solver or {})
        self._warm = None

    def _build(self, options: dict) -> None:
        cm, spec, N = self.cm, self.spec, self.N
        opti = ca.Opti()
        L = opti.variable(N + 1)
        X = opti.variable(3, N + 1)
        short = opti.variable()
        self.p_a0 = opti.parameter(3)
        self.p_th = opti.parameter(cm.n_theta) if cm.n_theta else None
        self.p_h = opti.parameter(N)
        self.p_lo, self.p_hi = opti.parameter(), opti.parameter()
        self.p_back = opti.parameter(N + 1)  # back-off of the margin at each node
        self.p_need = opti.parameter()
        self.p_first = opti.parameter()  # 1: the margin at node 0 is the controller's (reversal)
        th = [] if self.p_th is None else [self.p_th]
        tau = L * cm.base.tau_s
        opti.subject_to(X[:, 0] == self.p_a0)
        q = shoot(opti, cm.interval, X, [self.p_h[j] for j in range(N)], tau, th)
        tcr = [cm.tau_cr(X[:, j], *(th or [ca.DM.zeros(0, 1)])) for j in range(N + 1)]
        need = (1 + spec.margin + self.p_back) * ca.vertcat(*tcr)
        opti.subject_to(tau[0] >= self.p_first * need[0])
        opti.subject_to(tau[1:] >= need[1:])
        opti.subject_to(opti.bounded(spec.level_min, L, spec.level_max))
        opti.subject_to(opti.bounded(self.p_lo, L[0], self.p_hi))
        dL = L[1:] - L[:-1]
        opti.subject_to(opti.bounded(-spec.rate_max * self.p_h, dL, spec.rate_max * self.p_h))
        opti.subject_to(short >= 0)
        opti.subject_to(q[0] + short >= self.p_need)
        obj = q[1] if spec.objective == "work" else q[2]
        opti.minimize(obj + spec.progress_weight * cm.base.tau_s * short)
        # expanded into one SX graph: measured 0.155 -> 0.097 s per solve on the mismatch scene
        # (the estimator's single-shooting window is slower expanded, and is not). Not for
        # generated code: expanded, the horizon's 20 copies of the interval and their
        # derivatives are inlined (31 MB of assembly, minutes of gcc at -O1), where the
        # unexpanded NLP generates each function once and calls it
        expand = not options.get("jit", False)
        opti.solver("ipopt", solver_options({"expand": expand, **options}))
        self.opti, self.L, self.X, self.short, self.q = opti, L, X, short, q

    def move(self, xi: np.ndarray, level_now: float | None, h: list[float], need: float,
             backoff, start: tuple | None = None) -> dict:  # fmt: skip
        """The plan from the estimate ``xi`` with the level applied now (None at the reversal:
        free), sample lengths ``h`` of the horizon and the strain ``need``-ed over it. Returns the
        planned levels (``levels[1]`` is the move), the status and the solve statistics
        (``backoff``: the margin's back-off, one for all nodes or one per node; ``start``:
        :meth:`guess` of these arguments, if the caller has it already); an
        infeasible or failed solve gives the safest admissible move: towards level_max at the
        rate bound."""
        opti, spec = self.opti, self.spec
        opti.set_value(self.p_a0, xi[:3])
        if self.p_th is not None:
            opti.set_value(self.p_th, xi[4:])
        opti.set_value(self.p_h, h)
        first = level_now is None
        lo, hi = (spec.level_min, spec.level_max) if first else (level_now, level_now)
        opti.set_value(self.p_lo, lo)
        opti.set_value(self.p_hi, hi)
        opti.set_value(self.p_first, 1.0 if first else 0.0)
        opti.set_value(self.p_back, np.broadcast_to(backoff, (self.N + 1,)))
        opti.set_value(self.p_need, need)
        gl, gX = start if start is not None else self.guess(xi, level_now, h)
        opti.set_initial(self.L, gl)
        opti.set_initial(self.X, gX)
        opti.set_initial(self.short, 0.0)
        sol, status, stats, wall = run_ipopt(opti)
        ok = status == "Solve_Succeeded"
        if ok:
            # IPOPT relaxes bounds by ~1e-8 (bound_relax_factor): the moves are clipped to the
            # actuator's range, else the next solve's fixed first level can lie just outside it
            # (an empty bound: Invalid_Problem_Definition)
            levels = np.clip(np.array(sol.value(self.L)).ravel(), spec.level_min, spec.level_max)
            self._warm = (levels, np.array(sol.value(self.X)))
            shortfall = float(sol.value(self.short))
        else:
            self._warm = None
            start = spec.level_max if first else level_now
            levels = np.array([start, min(spec.level_max, start + spec.rate_max * h[0])])
            shortfall = float("nan")
        return {"levels": levels, "status": status, "fallback": not ok, "solve_s": wall,
                "iterations": int(stats.get("iter_count", -1)), "shortfall": shortfall}  # fmt: skip

    def reset(self) -> None:
        """Forget the previous plan (a new closed loop starts)."""
        self._warm = None

    def guess(self, xi, level_now, h):
        """The previous plan shifted by one sample, or a constant level from the estimate."""
        N = self.N
        if self._warm is not None:
            lv, X = self._warm
            lv = np.r_[lv[1:], lv[-1]]
            X = np.c_[X[:, 1:], X[:, -1:]]
            X[:, 0] = xi[:3]
            if level_now is not None:
                lv[0] = level_now
            return lv, X
        spec = self.spec
        lv0 = spec.level_max if level_now is None else level_now
        lv = np.full(N + 1, lv0)
        X = np.zeros((3, N + 1))
        X[:, 0] = xi[:3]
        tau = lv0 * self.cm.base.tau_s
        for j in range(N):
            r = self.cm.interval(x0=X[:, j], p=np.r_[h[j], tau, tau, xi[4:]])
            X[:, j + 1] = np.array(r["xf"]).ravel()
        return lv, X
