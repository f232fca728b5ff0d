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

import time

import casadi as ca
import numpy as np

from jamctl import buffers, interrupt
from jamctl.io.control_settings import ControlSettings
from jamctl.solvers.control.codegen import building
from jamctl.solvers.control.model import ControlModel
from jamctl.solvers.protocol.transcription import IPOPT_OPTIONS, shoot


def solver_options(extra: dict | None = None) -> dict:
    """IPOPT's options of the controller (its ``solver = "ipopt"``, and the rescue of a failed
    SQP solve): the protocol designs' (simple bounds as variable bounds, quiet), a small initial
    barrier parameter, and ``extra`` (e.g. code generation). The NLP starts next to its
    solution (the previous plan shifted): IPOPT's default mu_init = 0.1 first pushes such a
    start into the interior. Measured on the mismatch scene: median iterations 14 -> 8 with
    mu_init = 1e-4, the same moves (work equal to 1e-8). A rescue solves the SQP's problem to
    the SQP's accuracy: tolerance 1e-10 and no relaxation of the bounds (IPOPT's default
    relaxes them by 1e-8, so a move on the rate bound came 1e-8 off it, and the generated
    code's moves, rescued on a sample where the interpreted SQP was not, differed by 1e-8
    where both are otherwise equal to 5e-10)."""
    return {**IPOPT_OPTIONS, "ipopt.max_iter": 500, "ipopt.mu_init": 1e-4, "ipopt.tol": 1e-10,
            "ipopt.bound_relax_factor": 0.0, "calc_lam_p": False, **(extra or {})}  # fmt: skip


#: CasADi's SQP (``sqpmethod``, exact Hessian, line search) with its active-set QP solver
#: ``qrqp``, converged to 1e-9 in primal and dual infeasibility. From the previous plan shifted,
#: the active set barely changes between samples: measured on the layered scene, median 3 SQP
#: iterations against IPOPT's 11, 0.021 s per solve against 0.075 s, the same moves (work
#: equal to 2e-7). qpOASES was about as fast; OSQP missed its tolerance on 2 of 60 plans,
#: DAQP and PROXQP failed on all.
SQP_OPTIONS = {
    "qpsol": "qrqp",
    "qpsol_options": {"print_iter": False, "print_header": False, "error_on_fail": False},
    "max_iter": 100,
    "tol_pr": 1e-9,
    "tol_du": 1e-9,
    "detect_simple_bounds": True,
    "show_eval_warnings": False,  # NaN trial points are the line search's to handle
    "print_header": False,
    "print_iteration": False,
    "print_status": False,
    "print_time": False,
    "error_on_fail": False,
    # lam_p (the parameters' multipliers) is not used; computing it after a failed plan
    # evaluated the gradient at a NaN point and printed "Failed to calculate multipliers"
    "calc_lam_p": False,
}


def sqp_options(extra: dict | None = None) -> dict:
    """The controller's SQP options (:data:`SQP_OPTIONS`) and ``extra``."""
    return {**SQP_OPTIONS, **(extra or {})}


class NMPC:
    """The controller of one control scene (its model ``cm`` and ``[control]`` settings;
    ``solver``: further NLP options, e.g. generated code)."""

    def __init__(self, cm: ControlModel, spec: ControlSettings, solver: dict | None = None):
        self.cm, self.spec, self.N = cm, spec, spec.horizon
        self._extra = dict(solver or {})
        self._build()
        self._solvers: dict[str, ca.Function] = {}
        self._warm = None

    def _build(self) -> None:
        cm, spec, N = self.cm, self.spec, self.N
        opti = ca.Opti()
        L = opti.variable(N + 1)
        X = opti.variable(3, N + 1)
        short = opti.variable()
        p_a0 = opti.parameter(3)
        p_th = opti.parameter(cm.n_theta) if cm.n_theta else None
        p_h = opti.parameter(N)
        p_lo, p_hi = opti.parameter(), opti.parameter()
        p_back = opti.parameter(N + 1)  # back-off of the margin at each node
        p_need = opti.parameter()
        # 1 where a node's margin is a constraint: node 0 only at the reversal (later, its level
        # is the one applied), the others unless a zero-length sample repeats the node before
        # (duplicate active constraints make the QPs degenerate)
        p_on = opti.parameter(N + 1)
        th = [] if p_th is None else [p_th]
        tau = L * cm.base.tau_s
        opti.subject_to(X[:, 0] == p_a0)
        q = shoot(opti, cm.interval, X, [p_h[j] for j in range(N)], tau, th)
        tcr = [cm.tau_cr(X[:, j], *(th or [ca.DM.zeros(0, 1)])) for j in range(N + 1)]
        need = (1 + spec.margin + p_back) * ca.vertcat(*tcr)
        opti.subject_to(tau >= p_on * need)
        opti.subject_to(opti.bounded(spec.level_min, L, spec.level_max))
        opti.subject_to(opti.bounded(p_lo, L[0], p_hi))
        dL = L[1:] - L[:-1]
        opti.subject_to(opti.bounded(-spec.rate_max * p_h, dL, spec.rate_max * p_h))
        opti.subject_to(short >= 0)
        opti.subject_to(q[0] + short >= p_need)
        obj = q[1] if spec.objective == "work" else q[2]
        opti.minimize(obj + spec.progress_weight * cm.base.tau_s * short)
        # Opti states the problem; it is solved as a plain NLP (no Opti overhead per sample,
        # and the same problem for SQP and for IPOPT)
        self.nlp = {"x": opti.x, "p": opti.p, "f": opti.f, "g": opti.g}
        pars = [p_a0, *th, p_h, p_lo, p_hi, p_back, p_need, p_on]
        self._pack_p = ca.Function("pack_p", pars, [opti.p])
        self._pack_x = ca.Function("pack_x", [L, X, short], [opti.x])
        self._unpack_x = ca.Function("unpack_x", [opti.x], [L, X, short])
        self._g_bounds = ca.Function("g_bounds", [opti.p], [opti.lbg, opti.ubg])

    def solver(self, kind: str) -> ca.Function:
        """The NLP solver ``kind`` ("sqp" or "ipopt"), built on first use. Expanded into one SX
        graph: measured 0.155 -> 0.097 s per IPOPT solve on the mismatch scene. Not for
        generated code: expanded, the horizon's copies of the interval and their derivatives
        are inlined (31 MB of assembly, minutes of gcc at -O1), where the unexpanded NLP
        generates each function once and calls it. IPOPT as a rescue runs interpreted."""
        if kind not in self._solvers:
            extra = self._extra if kind == self.spec.solver else {}
            opts = {"expand": not extra.get("jit", False), **extra}
            opts = sqp_options(opts) if kind == "sqp" else solver_options(opts)
            plugin = "sqpmethod" if kind == "sqp" else "ipopt"
            with building(opts):  # generated code built in a directory of its own
                self._solvers[kind] = ca.nlpsol(f"nmpc_{kind}", plugin, self.nlp, opts)
        return self._solvers[kind]

    def move(self, xi: np.ndarray, level_now: float | None, h: list[float], need: float,
             backoff, start: tuple | None = None) -> dict:  # fmt: skip
        """The plan from the estimate ``xi`` with the level applied now (None at the reversal:
        free), sample lengths ``h`` of the horizon and the strain ``need``-ed over it. Returns the
        planned levels (``levels[1]`` is the move), the status and the solve statistics
        (``backoff``: the margin's back-off, one for all nodes or one per node; ``start``:
        :meth:`guess` of these arguments, if the caller has it already). A failed SQP solve is
        solved again by IPOPT from the same start; if that fails too (an infeasible OCP), the
        move is the safest admissible one: towards level_max at the rate bound."""
        spec = self.spec
        first = level_now is None
        lo, hi = (spec.level_min, spec.level_max) if first else (level_now, level_now)
        th = [xi[4:]] if self.cm.n_theta else []
        back = np.broadcast_to(backoff, (self.N + 1,))
        on = np.r_[1.0 if first else 0.0, [1.0 if hj > 0 else 0.0 for hj in h]]
        # every call on NumPy buffers: a plain CasADi call converts each value (measured: 30
        # against 130 us for the window's residuals, a tenth of a generated decision)
        p = buffers.call(self._pack_p, xi[:3], *th, h, lo, hi, back, need, on)[0]
        lbg, ubg = buffers.call(self._g_bounds, p)
        gl, gX = start if start is not None else self.guess(xi, level_now, h)
        x0 = buffers.call(self._pack_x, gl, gX, 0.0)[0]
        free = np.full(x0.size, np.inf)
        wall, iters, tried = 0.0, 0, []
        for kind in [spec.solver] + (["ipopt"] if spec.solver == "sqp" else []):
            solver = self.solver(kind)
            t0 = time.perf_counter()
            try:
                x = buffers.call(solver, x0=x0, p=p, lbx=-free, ubx=free, lbg=lbg, ubg=ubg)[0]
            except RuntimeError as err:  # a solver that stopped on an error: its status
                interrupt.check(err)
                x = None
            wall += time.perf_counter() - t0
            stats = buffers.stats(solver) or {}
            iters += int(stats.get("iter_count", 0))
            status = stats.get("return_status", "failed")
            tried.append(f"{kind}: {status}")
            ok = x is not None and bool(stats.get("success", False))
            if ok:
                break
        if ok:
            L, X, short = buffers.call(self._unpack_x, x)
            # the solvers relax bounds by ~1e-8: the moves are clipped to the actuator's range,
            # else the next solve's fixed first level can lie just outside it (an empty bound)
            levels = np.clip(L.ravel(), spec.level_min, spec.level_max)
            self._warm = (levels, X)
            shortfall = float(short.item())
        else:
            self._warm = None
            start = spec.level_max if first else level_now
            levels = np.array([start, min(spec.level_max, start + spec.rate_max * h[0])])
            shortfall = float("nan")
        return {"levels": levels, "status": "; ".join(tried), "fallback": not ok,
                "solve_s": wall, "iterations": iters, "shortfall": shortfall}  # fmt: skip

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
