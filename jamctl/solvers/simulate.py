"""Time integration of the layer DAE (IDAS) through a traction schedule, with jamming handled.

Jamming criterion (:mod:`jamctl.solvers.jamming`; docs: The model): by default the stress. A cell is
*jammed* when its margin ``|tau_b|/tau_cr(A) - 1`` (Eq. 7) falls to ``jam_margin``, and flows again
when the traction exceeds tau_cr of its frozen orientation by that tolerance. A jammed cell is
frozen exactly (``u = 0``, no orientation change, no orientational flux). In the homogeneous
planar model the first constant-traction stretch after t = 0 is decided in strain space first
(:func:`jamming.held_reversal`): where the traction never falls to tau_cr along the orientation
path, that stretch cannot jam, whatever the margin's minimum. The optional ``rate`` criterion
(``jam_rate_fraction`` x the steady rate) is kept for users who want "practically stopped".
Events are located without IDAS events (casadi issue 4393): after each output step the
criterion is checked, and a crossing is located by the Illinois method
(:mod:`jamctl.solvers.roots`) on the length of a re-integrated step.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from jamctl import buffers, interrupt
from jamctl.discretise import layer as daemod
from jamctl.discretise.setup import Setup
from jamctl.integrators import failure
from jamctl.io.schedule import Schedule, Segment, ramp
from jamctl.model import equations as model
from jamctl.model.strain import SolverError
from jamctl.solvers import jamming
from jamctl.solvers.roots import illinois


@dataclass
class Trajectory:
    """Recorded path: one row per output time (both sides of a jump are recorded)."""

    t: list = field(default_factory=list)
    level: list = field(default_factory=list)  # tau_b / tau_cr^s (signed)
    x: list = field(default_factory=list)  # [cell orientations..., overall strain]
    omega: list = field(default_factory=list)  # cell rates (>= 0)
    sign: list = field(default_factory=list)  # traction direction
    flow: list = field(default_factory=list)  # cell flags (1 flowing, 0 jammed)
    tau_cr: list = field(default_factory=list)  # Eq. (7) per cell (units of sigma_n)
    events: list = field(default_factory=list)  # (t, "jam"/"unjam", [cells])
    #: IDAS calls that failed and were integrated again in shorter steps: (t, why)
    retries: list = field(default_factory=list)
    held: jamming.HeldReversal | None = None  # strain-space decision of the first hold

    def arrays(self) -> dict:
        keys = ("t", "level", "x", "omega", "sign", "flow", "tau_cr")
        return {k: np.asarray(getattr(self, k)) for k in keys}


@dataclass(frozen=True)
class Loading:
    """What drives one stretch of integration: the schedule segment (None during the
    pre-shear), the traction direction ``s``, which cells flow (``flow[i]`` in {0, 1}) and
    whether a flowing cell may jam here (False where strain space decided it cannot)."""

    seg: Segment | None
    s: float
    flow: np.ndarray
    can_jam: bool = True


#: Relative margin by which a jammed cell's rate must exceed the threshold to flow again
#: (rate criterion; the margin criterion uses ``jamming.UNJAM_SLACK``).
UNJAM_MARGIN = 1e-6
#: Output points per IDAS call (one call integrates CHUNK output intervals).
CHUNK = 50


class Simulator:
    """Integrates one :class:`Setup` through a :class:`Schedule`."""

    def __init__(self, setup: Setup):
        self.setup = setup
        self.layer = daemod.layer_dae(setup.cells, setup.reduction, setup.beta)
        self.chunk_idas = daemod.segment_integrator(
            setup.cells, setup.reduction, setup.beta, setup.reltol, setup.abstol, CHUNK
        )
        self.rates_chunk = daemod.mapped_rates(setup.cells, setup.reduction, setup.beta, CHUNK)
        self.constants = self.layer.constants(
            setup.rg, setup.mu_s, setup.mu_1, setup.H_over_d, setup.alpha, setup.coupling,
            setup.shape,
        )  # fmt: skip
        self.n = model.state_size(setup.reduction)
        self.threshold = setup.jam_rate_fraction * setup.omega_ref
        self.by_margin = setup.jam_criterion == "margin"
        self.eps = setup.jam_margin
        self._tcr_memo = None  # (state, direction, tau_cr) of the last single state asked
        self.retries: list = []  # this run's failed IDAS calls, walked in shorter steps
        N = setup.cells  # Eq. (5) eta per cell, for Eq. (7): already in the constants of P
        self.eta = self.constants[2 * N : 3 * N]

    @cached_property
    def step_idas(self):
        """IDAS with one output per call (short intervals, event location): built on first use
        (cached per layer and tolerance), so runs that never need it do not pay for it."""
        S = self.setup
        return daemod.segment_integrator(S.cells, S.reduction, S.beta, S.reltol, S.abstol)

    # ---- cell-local closed forms ------------------------------------------------------------
    def _cells(self, x):
        return x[:-1].reshape(self.setup.cells, self.n)

    def _closed(self, x, tau_abs, s):
        """Closed-form ``(p, u, omega)`` arrays of all cells at traction(s) ``tau_abs``."""
        S = self.setup
        return daemod.closed_form_cells(
            self._cells(x),
            tau_abs,
            s,
            S.rg,
            S.mu_s,
            S.mu_1,
            S.beta,
            S.H_over_d,
            S.coupling,
            S.reduction,
            S.shape,
        )

    def _z_guess(self, x, tau_abs, s, flow):
        p, u, _ = self._closed(x, np.where(flow > 0, tau_abs, 0.0), s)  # jammed: u = 0, p at rest
        z = np.empty(2 * self.setup.cells)
        z[0::2], z[1::2] = p, u
        return z

    def critical_shear(self, X, s) -> np.ndarray:
        """Eq. (7) ``tau_cr`` (units of sigma_n) of every cell of each row of states ``X``
        (K, N n + 1) in direction ``s``: (K, N), one CasADi call."""
        S = self.setup
        X = np.atleast_2d(X)
        K = X.shape[0]
        memo = self._tcr_memo  # one state asked twice at a segment start
        if K == 1 and memo is not None and memo[1] == s and np.array_equal(memo[0], X[0]):
            return memo[2].copy()
        cells = X[:, :-1].reshape(K * S.cells, self.n)
        tcr = daemod.critical_shear_cells(
            cells, s, np.tile(self.eta, K), S.mu_s, S.coupling, S.reduction
        ).reshape(K, S.cells)
        if K == 1:
            self._tcr_memo = (X[0].copy(), s, tcr.copy())
        return tcr

    def margins(self, x, tau_abs, s) -> np.ndarray:
        """Stress margin ``|tau_b|/tau_cr(A_i) - 1`` of every cell of state ``x`` (Eq. 7)."""
        return jamming.stress_margin(tau_abs, self.critical_shear(x, s)[0])

    def _jam_distance(self, X, taus, s, omegas, tcr=None):
        """Criterion per output row and cell, ``<= 0`` where a flowing cell is jammed by it:
        ``m/eps - 1`` (margin) or ``omega/threshold - 1`` (rate). ``X`` rows of states,
        ``tcr`` their :meth:`critical_shear` if already known."""
        if not self.by_margin:
            return np.asarray(omegas, float) / self.threshold - 1.0
        tcr = self.critical_shear(X, s) if tcr is None else tcr
        m = jamming.stress_margin(np.asarray(taus, float)[:, None], tcr)
        return m / self.eps - 1.0

    def _would_flow(self, x, tau_abs, s, flow=None, can_jam=True):
        """Cells that flow at traction ``tau_abs``. A flowing cell (or every cell, ``flow``
        None) flows if the criterion is above its tolerance (above 0 where ``can_jam`` is
        False); a jammed cell (``flow[i] == 0``) must beat it by a relative slack (a cell jammed
        at the tolerance and reloaded to the same traction stays jammed: no chattering)."""
        N = self.setup.cells
        jammed = np.zeros(N, bool) if flow is None else flow == 0
        if self.by_margin:
            m = self.margins(x, tau_abs, s)
            need = np.where(jammed, self.eps * (1 + jamming.UNJAM_SLACK), self.eps)
            if not can_jam:
                need = np.where(jammed, need, 0.0)
            return (m > need).astype(float)
        thr = np.full(N, self.threshold)
        thr[jammed] *= 1 + UNJAM_MARGIN
        if not can_jam:
            thr[~jammed] = 0.0
        return (self._closed(x, tau_abs, s)[2] > thr).astype(float)

    def _unjam_tractions(self, x, s, jammed):
        """Traction magnitudes at which each ``jammed`` cell would flow again (inf for the other
        cells). Margin criterion: ``(1 + eps (1 + UNJAM_SLACK)) tau_cr`` of the frozen
        orientation, in closed form. Rate criterion: where the cell's rate would reach the
        unjam threshold (inf where none up to 1e8 does), as follows.

        The rate grows with the traction, so the root is bracketed by doubling and found by
        bisection on all jammed cells at once (64 halvings: the upper end of the bracket, within
        ~1e-19 of the root relative to the bracket, with a rate above the threshold)."""
        if self.by_margin:
            tcr = self.critical_shear(x, s)[0]
            return np.where(jammed, (1 + self.eps * (1 + jamming.UNJAM_SLACK)) * tcr, np.inf)
        thr = self.threshold * (1 + UNJAM_MARGIN)

        def above(tau):
            return self._closed(x, np.where(jammed, tau, 0.0), s)[2] > thr

        lo, hi = np.zeros(self.setup.cells), np.ones(self.setup.cells)
        while True:
            grow = jammed & ~above(hi) & (hi <= 1e8)
            if not grow.any():
                break
            hi = np.where(grow, 2.0 * hi, hi)
        reachable = jammed & (hi <= 1e8)
        for _ in range(64):
            mid = 0.5 * (lo + hi)
            up = above(mid)
            hi, lo = np.where(up, mid, hi), np.where(up, lo, mid)
        return np.where(reachable, hi, np.inf)

    # ---- one IDAS step ----------------------------------------------------------------------
    def _inputs(self, x, ld: Loading, ta, tb):
        """IDAS parameters of the interval [ta, tb] (traction linear on it) and z start."""
        S = self.setup
        tau_a, tau_b = abs(ld.seg.level(ta)) * S.tau_scale, abs(ld.seg.level(tb)) * S.tau_scale
        P = self.layer.param_vector(tb - ta, tau_a, tau_b, ld.s, ld.flow, constants=self.constants)
        return P, self._z_guess(x, tau_a, ld.s, ld.flow)

    def _step(self, x, ld: Loading, ta, tb):
        P, z0 = self._inputs(x, ld, ta, tb)
        try:
            X, Z, Q = self.step_idas.outputs(x[:-1], z0, P)
        except RuntimeError as err:
            interrupt.check(err)
            raise _StepFailed(failure(err)) from None
        xf, zf = np.r_[X.ravel(), x[-1] + Q[0]], Z.ravel()
        if not (np.isfinite(xf).all() and np.isfinite(zf).all()):
            raise _StepFailed("non-finite state")
        omega = buffers.call(self.layer.rates, xf[:-1], zf, P, 1.0)[0].ravel()
        return xf, omega

    def _chunk(self, x, ld: Loading, ta, tb):
        """One IDAS call over [ta, tb] with CHUNK outputs: ``[(t_k, x_k, omega_k)]`` and the
        cells' tau_cr at each output (rows; None where the chunk was walked step by step).

        An interval no longer than ``output_dt`` is one single-output call (output points force
        IDAS to stop). On IDAS failure the interval is walked with single, halving steps."""
        S = self.setup
        if tb - ta <= S.output_dt * (1 + 1e-9):
            xn, om, t = self._robust_step(x, ld, ta, tb)  # t < tb after halving:
            return [(t, xn, om)], None  # the caller goes on
        P, z0 = self._inputs(x, ld, ta, tb)
        try:
            X, Z, Q = self.chunk_idas.outputs(x[:-1], z0, P)
            if not (np.isfinite(X).all() and np.isfinite(Z).all() and np.isfinite(Q).all()):
                raise RuntimeError("non-finite state")
        except RuntimeError as err:
            interrupt.check(err)
            self.retries.append((ta, failure(err)))
            out, t = [], ta
            while t < tb - 1e-12 * max(1.0, tb):
                xs = x if not out else out[-1][1]
                xn, om, t = self._robust_step(xs, ld, t, min(tb, t + (tb - ta) / CHUNK))
                out.append((t, xn, om))
                tau = abs(ld.seg.level(t)) * S.tau_scale
                d = self._jam_distance(xn[None, :], [tau], ld.s, om[None, :])[0]
                if ld.can_jam and np.any((ld.flow > 0) & (d <= 0)):
                    break  # a cell reached the jamming criterion: the caller locates it
            return out, None
        om, tcr = (v.T for v in buffers.call(self.rates_chunk, X, Z, P, 1.0))
        ts = ta + (tb - ta) * np.arange(1, CHUNK + 1) / CHUNK
        XQ = np.vstack([X, x[-1] + Q]).T
        return list(zip(ts, XQ, om)), tcr

    def _robust_step(self, x, ld: Loading, ta, tb):
        """Step ``ta -> tb``; on IDAS failure, retry with halved steps (reported if hopeless)."""
        try:
            return self._step(x, ld, ta, tb) + (tb,)
        except _StepFailed as err:
            self.retries.append((ta, str(err)))
            h = tb - ta
            while h > 1e-9 * max(1.0, abs(ta)):
                h *= 0.5
                try:
                    return self._step(x, ld, ta, ta + h) + (ta + h,)
                except _StepFailed:
                    continue
            raise SolverError(
                f"IDAS failed on the layer DAE at t_hat={ta:.6g} "
                f"(level {ld.seg.level(ta):+.4g}): {err}"
            ) from None

    # ---- driver -----------------------------------------------------------------------------
    def run(
        self, schedule: Schedule, progress: Callable[[float], None] | None = None
    ) -> Trajectory:
        """Integrate through every segment of ``schedule``; the recorded :class:`Trajectory`."""
        self.retries = []
        run = Stepper(self, schedule.pre, held=self._decide_hold(schedule))
        for seg in schedule.segments():
            run.advance(seg, progress)
        run.trajectory.retries = self.retries
        return run.trajectory

    def _decide_hold(self, schedule: Schedule) -> jamming.HeldReversal | None:
        """Strain-space decision of the first constant-traction stretch (margin criterion,
        planar model), or None where it does not apply. It applies wherever the homogeneous
        problem is exact: one cell, or a layer whose cells all start alike (same orientation and
        r_g: with zero-flux faces a uniform layer stays uniform, MODEL.md), where every cell
        then follows the same strain path."""
        S = self.setup
        hold = schedule.first_hold()
        a0 = np.asarray(S.a0, float).reshape(S.cells, -1)
        uniform = bool(np.all(a0 == a0[0]) and np.all(np.asarray(S.rg) == S.rg[0]))
        if not (self.by_margin and uniform and S.reduction == "planar" and hold):
            return None
        level, until = hold
        return jamming.held_reversal(
            a0[0], float(np.sign(level)), abs(level), until, S.tau_scale, self.eps,
            float(S.rg[0]), S.mu_s, S.mu_1, S.beta, S.H_over_d, S.coupling, shape=S.shape,
        )  # fmt: skip

    def _start(self, schedule: Schedule, tr: Trajectory) -> tuple[np.ndarray, Loading]:
        """The steady pre-shear: state (cell orientations, strain 0) and its loading."""
        x = np.concatenate([np.asarray(self.setup.a0, float).ravel(), [0.0]])
        s = float(np.sign(schedule.pre))
        flow = self._would_flow(x, abs(schedule.pre) * self.setup.tau_scale, s)
        self._record(tr, 0.0, schedule.pre, x, s, flow)
        return x, Loading(seg=None, s=s, flow=flow)

    def _enter(self, x, ld: Loading, seg: Segment, tr: Trajectory) -> Loading:
        """The loading at the start of ``seg``: its direction, which cells flow there and
        whether they may jam (not in a hold that strain space decided cannot jam)."""
        s = seg.sign or ld.s
        held = tr.held
        can_jam = held is None or held.jams or seg.t0 >= held.until or seg.t1 <= 0
        flow = self._would_flow(x, abs(seg.v0) * self.setup.tau_scale, s, ld.flow, can_jam)
        self._note_changes(tr, seg.t0, ld.flow, flow)
        self._record(tr, seg.t0, seg.v0, x, s, flow)
        return Loading(seg=seg, s=s, flow=flow, can_jam=can_jam)

    def _advance(self, t, x, ld: Loading, tr: Trajectory):
        """One chunk of at most CHUNK outputs from ``t``, stopped at a jam or an unjam event:
        the new ``(t, x, loading)``."""
        seg, S = ld.seg, self.setup
        t_next = min(seg.t1, t + CHUNK * S.output_dt)
        t_unjam = self._next_unjam(x, ld, t, t_next)
        if t_unjam is not None:
            t_next = t_unjam
        if not np.any(ld.flow) and t_unjam is None:
            # every cell jammed and nothing can unjam before t_next: the state is frozen
            # exactly, so there is nothing to integrate (no creeping, no cost)
            self._record(tr, t_next, seg.level(t_next), x, ld.s, ld.flow, np.zeros(S.cells))
            return t_next, x, ld
        outs, tcr = self._chunk(x, ld, t, t_next)
        X = np.array([xk for _, xk, _ in outs])
        if tcr is None:
            tcr = self.critical_shear(X, ld.s)
        k_jam = None
        if ld.can_jam:
            taus = [abs(seg.level(tk)) * S.tau_scale for tk, _, _ in outs]
            omegas = np.array([om for _, _, om in outs])
            dist = self._jam_distance(X, taus, ld.s, omegas, tcr)
            hit = np.any((dist <= 0) & (ld.flow > 0), axis=1)
            k_jam = int(np.argmax(hit)) if hit.any() else None
        last = len(outs) - 1 if k_jam is None else k_jam
        self._record_rows(tr, outs[:last], seg, ld.s, ld.flow, tcr[:last])
        tc = None  # tau_cr of the row recorded last (known unless a jam was located)
        if k_jam is not None:
            t_a, x_a = (t, x) if k_jam == 0 else outs[k_jam - 1][:2]
            t, x, omega, dist = self._locate_jam(x_a, ld, t_a, outs[k_jam][0])
            flow = ld.flow.copy()
            flow[(ld.flow > 0) & (dist <= self._accept)] = 0.0
        else:
            t, x, omega = outs[-1]
            tc = tcr[-1]
            flow = ld.flow
            if t_unjam is not None and t == t_unjam:
                tau = abs(seg.level(t)) * S.tau_scale * (1 + 2 * UNJAM_MARGIN)
                flow = np.maximum(ld.flow, self._would_flow(x, tau, ld.s, ld.flow))
        if not np.array_equal(flow, ld.flow):
            self._note_changes(tr, t, ld.flow, flow)
            ld = replace(ld, flow=flow)
        self._record(tr, t, seg.level(t), x, ld.s, ld.flow, omega, tc)
        return t, x, ld

    @property
    def _accept(self) -> float:
        """Largest criterion value (relative to its tolerance) at which a located jam is
        accepted: the root finder returns the bracket end at or just past the crossing."""
        return jamming.ACCEPT_SLACK if self.by_margin else 1e-6

    def _next_unjam(self, x, ld: Loading, ta, tb):
        """Earliest time in (ta, tb] at which a ramp lets a jammed cell flow (None if none)."""
        seg = ld.seg
        if np.all(ld.flow > 0) or abs(seg.v1) <= abs(seg.v0):
            return None
        lv = self._unjam_tractions(x, ld.s, ld.flow == 0) / self.setup.tau_scale
        # |level(t)| = lv on the ramp
        tt = seg.t0 + (seg.t1 - seg.t0) * (lv - abs(seg.v0)) / (abs(seg.v1) - abs(seg.v0))
        tt = tt[(ta < tt) & (tt <= tb)]
        return float(tt.min()) if tt.size else None

    def _locate_jam(self, x, ld: Loading, ta, tb):
        """First time in (ta, tb] at which a flowing cell meets the jamming criterion:
        ``(t, x, omega, criterion per cell)`` there."""
        tau_scale, seg, flowing = self.setup.tau_scale, ld.seg, ld.flow > 0

        def dist(t, xt, om):
            tau = [abs(seg.level(t)) * tau_scale]
            return self._jam_distance(xt[None, :], tau, ld.s, np.atleast_2d(om))[0]

        f_a = 1.0  # the start of the bracket, where the criterion is not met
        if self.by_margin:  # its true value there (a better first secant)
            m_a = self.margins(x, abs(seg.level(ta)) * tau_scale, ld.s)[flowing]
            f_a = max(float(np.log(np.min(m_a) / self.eps)), 1e-12)

        def f(t):
            if t <= ta:
                return f_a
            try:
                xt, om = self._step(x, ld, ta, t)
            except _StepFailed:
                # IDAS fails only past the jamming point (beta > 1 reaches u = 0 in finite
                # time): treat as "jammed by then" so that the bracket shrinks towards ta
                return -1.0
            # in log form: the margin (or the rate) decays about exponentially near a jam, so
            # log(m/eps) is nearly linear in t and regula falsi converges in a few steps
            # (20 -> 5 per event on the Fig. 4 case); where m <= 0 (past gamma_cr, beta > 1)
            # a negative sentinel, as for a failed step
            d = float(np.min(dist(t, xt, om)[flowing]))
            return float(np.log1p(d)) if d > -1.0 else -50.0

        # the chunk's integration met the criterion at tb; the re-integrated step (another
        # output grid, so another error of the size of the tolerances) may not yet: extend the
        # bracket within the segment until it does
        fb, tb0 = f(tb), tb
        while fb > 0 and tb < seg.t1:
            tb = min(seg.t1, tb + 2.0 * (tb - ta))
            fb = f(tb)
        if fb > 0:
            raise SolverError(
                f"jam at t_hat={tb0:.6g} (criterion met by one IDAS call) not confirmed by "
                f"re-integration up to t_hat={tb:.6g}: the tolerances are too loose for the "
                "criterion; tighten solver.reltol or raise solver.jam_margin"
            )
        # f is known to the re-integration's noise (~1e-10 here): stop once |f| <= 1e-9, i.e.
        # the criterion met to 1e-9 of its tolerance (13 -> 4 evaluations per event)
        ftol = 1e-9 if self.by_margin else 0.0
        tj = illinois(f, ta, tb, xtol=1e-12 * max(1.0, tb), rtol=0.0, ftol=ftol)
        xj, om = self._step(x, ld, ta, tj)
        return tj, xj, om, dist(tj, xj, om)

    def _note_changes(self, tr, t, old, new):
        jam = np.nonzero((old > 0) & (new == 0))[0]
        unjam = np.nonzero((old == 0) & (new > 0))[0]
        if len(jam):
            tr.events.append((t, "jam", jam.tolist()))
        if len(unjam):
            tr.events.append((t, "unjam", unjam.tolist()))

    def _record(self, tr, t, level, x, s, flow, omega=None, tau_cr=None):
        """Append one output row; ``omega`` and ``tau_cr`` (of ``x``) are computed if not
        given."""
        tr.tau_cr.append(self.critical_shear(x, s)[0] if tau_cr is None else tau_cr)
        if omega is None:
            S = self.setup
            omega = self._closed(x, np.where(flow > 0, abs(level) * S.tau_scale, 0.0), s)[2]
        tr.t.append(t)
        tr.level.append(level)
        tr.x.append(x.copy())
        tr.omega.append(np.asarray(omega, float) * (flow > 0))
        tr.sign.append(s)
        tr.flow.append(np.asarray(flow, float).copy())

    def _record_rows(self, tr, outs, seg, s, flow, tau_cr):
        """Append the rows ``outs = [(t, x, omega), ...]`` of one chunk at once, each as
        :meth:`_record` would with its ``omega`` and ``tau_cr`` given (the same values: one copy
        per chunk instead of one per row)."""
        if not outs:
            return
        n, fl = len(outs), np.asarray(flow, float)
        tr.t.extend(tk for tk, _, _ in outs)
        tr.level.extend(seg.level(tk) for tk, _, _ in outs)
        tr.x.extend(np.array([xk for _, xk, _ in outs], float))
        tr.omega.extend(np.array([om for _, _, om in outs], float) * (fl > 0))
        tr.sign.extend([s] * n)
        tr.flow.extend(np.tile(fl, (n, 1)))
        tr.tau_cr.extend(tau_cr[:n])


class Stepper:
    """A simulation advanced one schedule segment at a time, from the steady pre-shear at level
    ``pre``: a plant under feedback, whose traction is decided while it runs.

    :meth:`Simulator.run` is this, segment after segment of a known schedule; ``held`` is its
    strain-space decision of the first constant stretch (None here: the schedule is not known
    in advance, so every stretch is checked for jamming as it is integrated)."""

    def __init__(self, sim: Simulator, pre: float, held: jamming.HeldReversal | None = None):
        self.sim = sim
        self.trajectory = Trajectory()
        self.x, self.loading = sim._start(Schedule(pre=pre, points=((0.0, pre),)), self.trajectory)
        self.trajectory.held = held
        self.t = 0.0

    def advance(self, seg: Segment, progress: Callable[[float], None] | None = None) -> None:
        """Integrate through ``seg`` (one sign, starting where the last one ended)."""
        sim, tr = self.sim, self.trajectory
        ld = sim._enter(self.x, self.loading, seg, tr)
        t, x = seg.t0, self.x
        while t < seg.t1 - 1e-12 * max(1.0, seg.t1):
            interrupt.check()
            t, x, ld = sim._advance(t, x, ld, tr)
            if progress is not None:
                progress(t)
        self.t, self.x, self.loading = t, x, ld

    def ramp(self, t1: float, v0: float, v1: float) -> None:
        """Advance to ``t1`` under the level linear from ``v0`` to ``v1`` (split where it
        changes sign, as a schedule is)."""
        if t1 > self.t:
            for seg in ramp(self.t, t1, v0, v1):
                self.advance(seg)

    @property
    def jammed(self) -> bool:
        """Whether any cell is jammed now."""
        return bool(np.any(self.loading.flow == 0))

    @property
    def rate(self) -> float:
        """The overall shear rate now (the mean of the cells' rates, d gamma/d t_hat >= 0)."""
        return float(np.mean(self.trajectory.omega[-1]))


class _StepFailed(Exception):
    pass


def run_timed(setup: Setup, schedule: Schedule, progress=None):
    """Run and time one case: ``(Trajectory, wall seconds)``."""
    t0 = time.perf_counter()
    tr = Simulator(setup).run(schedule, progress)
    return tr, time.perf_counter() - t0
