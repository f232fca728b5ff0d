"""Time integration of the layer DAE (IDAS) through a traction schedule, with jamming handled.

Jamming criterion (documented in the README): a cell is *jammed* when its shear rate is at most
``eps * omega_ref`` (``eps = jam_rate_fraction``, ``omega_ref`` the steady rate before the
reversal). Physically the rate vanishes only when ``|tau_b| <= tau_cr`` (Eq. 7), which for
``beta <= 1`` is approached asymptotically; the criterion turns that approach into an event.
A jammed cell is frozen exactly (``u = 0``, no orientation change, no orientational flux), and
flows again when the traction would drive it faster than ``eps * omega_ref`` (one threshold both
ways, so no chattering). Events are located without IDAS events (casadi issue 4393): after each
output step the cell rates are checked, and a crossing is located by the Illinois method
(:mod:`jamctl.solvers.roots`) on the length of a re-integrated step.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from jamctl import interrupt
from jamctl.discretise import layer as daemod
from jamctl.discretise.setup import Setup
from jamctl.io.schedule import Schedule, Segment
from jamctl.model import equations as model
from jamctl.model.strain import SolverError
from jamctl.solvers.roots import illinois


@dataclass
class Trajectory:
    """Recorded path: one row per output time (both sides of a jump are recorded)."""

    t: list = field(default_factory=list)
    level: list = field(default_factory=list)  # tau_b / tau_cr^s (signed)
    x: list = field(default_factory=list)  # [cell orientations..., overall strain]
    omega: list = field(default_factory=list)  # cell rates (>= 0)
    sign: list = field(default_factory=list)  # traction direction
    events: list = field(default_factory=list)  # (t, "jam"/"unjam", [cells])

    def arrays(self) -> dict:
        return {k: np.asarray(getattr(self, k)) for k in ("t", "level", "x", "omega", "sign")}


@dataclass(frozen=True)
class Loading:
    """What drives one stretch of integration: the schedule segment (None during the
    pre-shear), the traction direction ``s`` and which cells flow (``flow[i]`` in {0, 1})."""

    seg: Segment | None
    s: float
    flow: np.ndarray


#: Relative margin by which a jammed cell's rate must exceed the threshold to flow again.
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
            setup.rg, setup.mu_s, setup.mu_1, setup.H_over_d, setup.alpha, setup.coupling
        )
        self.n = model.state_size(setup.reduction)
        self.threshold = setup.jam_rate_fraction * setup.omega_ref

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
        )

    def _z_guess(self, x, tau_abs, s, flow):
        p, u, _ = self._closed(x, np.where(flow > 0, tau_abs, 0.0), s)  # jammed: u = 0, p at rest
        z = np.empty(2 * self.setup.cells)
        z[0::2], z[1::2] = p, u
        return z

    def _would_flow(self, x, tau_abs, s, flow=None):
        """Cells that flow at traction ``tau_abs``; a jammed cell (``flow[i] == 0``) must beat the
        threshold by the relative margin ``UNJAM_MARGIN`` (a cell jammed at the threshold and
        reloaded to the same critical shear stays jammed instead of chattering)."""
        thr = np.full(self.setup.cells, self.threshold)
        if flow is not None:
            thr[flow == 0] *= 1 + UNJAM_MARGIN
        return (self._closed(x, tau_abs, s)[2] > thr).astype(float)

    def _unjam_tractions(self, x, s, jammed):
        """Traction magnitudes at which each ``jammed`` cell's rate would reach the unjam
        threshold (inf for the other cells, and where none up to 1e8 does).

        The rate grows with the traction, so the root is bracketed by doubling and found by
        bisection on all jammed cells at once (64 halvings: the upper end of the bracket, within
        ~1e-19 of the root relative to the bracket, with a rate above the threshold)."""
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
            r = self.step_idas(x0=x[:-1], z0=z0, p=P)
        except RuntimeError as err:
            interrupt.check(err)
            raise _StepFailed(str(err).splitlines()[-1][:200]) from None
        xf = np.r_[np.array(r["xf"]).ravel(), x[-1] + float(r["qf"])]
        zf = np.array(r["zf"]).ravel()
        if not (np.all(np.isfinite(xf)) and np.all(np.isfinite(zf))):
            raise _StepFailed("non-finite state")
        omega = np.array(self.layer.rates(xf[:-1], zf, P, 1.0)).ravel()
        return xf, omega

    def _chunk(self, x, ld: Loading, ta, tb):
        """One IDAS call over [ta, tb] with CHUNK outputs: ``[(t_k, x_k, omega_k)]``.

        An interval no longer than ``output_dt`` is one single-output call (output points force
        IDAS to stop). On IDAS failure the interval is walked with single, halving steps."""
        S = self.setup
        if tb - ta <= S.output_dt * (1 + 1e-9):
            xn, om, t = self._robust_step(x, ld, ta, tb)  # t < tb after halving:
            return [(t, xn, om)]  # the caller goes on
        P, z0 = self._inputs(x, ld, ta, tb)
        try:
            r = self.chunk_idas(x0=x[:-1], z0=z0, p=P)
            X, Z = np.array(r["xf"]), np.array(r["zf"])
            Q = np.array(r["qf"]).ravel()
            if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Z))):
                raise RuntimeError("non-finite state")
        except RuntimeError as err:
            interrupt.check(err)
            out, t = [], ta
            while t < tb - 1e-12 * max(1.0, tb):
                xs = x if not out else out[-1][1]
                xn, om, t = self._robust_step(xs, ld, t, min(tb, t + (tb - ta) / CHUNK))
                out.append((t, xn, om))
                if np.any((ld.flow > 0) & (om <= self.threshold)):
                    break  # a cell reached the jamming criterion: the caller locates it
            return out
        om = np.array(self.rates_chunk(X, Z, P, 1.0)).T
        ts = ta + (tb - ta) * np.arange(1, CHUNK + 1) / CHUNK
        XQ = np.vstack([X, x[-1] + Q]).T
        return list(zip(ts, XQ, om))

    def _robust_step(self, x, ld: Loading, ta, tb):
        """Step ``ta -> tb``; on IDAS failure, retry with halved steps (reported if hopeless)."""
        try:
            return self._step(x, ld, ta, tb) + (tb,)
        except _StepFailed as err:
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
        tr = Trajectory()
        x, ld = self._start(schedule, tr)
        for seg in schedule.segments():
            ld = self._enter(x, ld, seg, tr)
            t = seg.t0
            while t < seg.t1 - 1e-12 * max(1.0, seg.t1):
                interrupt.check()
                t, x, ld = self._advance(t, x, ld, tr)
                if progress is not None:
                    progress(t)
        return tr

    def _start(self, schedule: Schedule, tr: Trajectory) -> tuple[np.ndarray, Loading]:
        """The steady pre-shear: state (cell orientations, strain 0) and its loading."""
        x = np.concatenate([np.asarray(self.setup.a0, float).ravel(), [0.0]])
        s = float(np.sign(schedule.pre))
        flow = self._would_flow(x, abs(schedule.pre) * self.setup.tau_scale, s)
        self._record(tr, 0.0, schedule.pre, x, s, flow)
        return x, Loading(seg=None, s=s, flow=flow)

    def _enter(self, x, ld: Loading, seg: Segment, tr: Trajectory) -> Loading:
        """The loading at the start of ``seg``: its direction, and which cells flow there."""
        s = seg.sign or ld.s
        flow = self._would_flow(x, abs(seg.v0) * self.setup.tau_scale, s, ld.flow)
        self._note_changes(tr, seg.t0, ld.flow, flow)
        self._record(tr, seg.t0, seg.v0, x, s, flow)
        return Loading(seg=seg, s=s, flow=flow)

    def _advance(self, t, x, ld: Loading, tr: Trajectory):
        """One chunk of at most CHUNK outputs from ``t``, stopped at a jam or an unjam event:
        the new ``(t, x, loading)``."""
        seg = ld.seg
        t_next = min(seg.t1, t + CHUNK * self.setup.output_dt)
        t_unjam = self._next_unjam(x, ld, t, t_next)
        if t_unjam is not None:
            t_next = t_unjam
        if not np.any(ld.flow) and t_unjam is None:
            # every cell jammed and nothing can unjam before t_next: the state is frozen
            # exactly, so there is nothing to integrate (no creeping, no cost)
            self._record(tr, t_next, seg.level(t_next), x, ld.s, ld.flow,
                         np.zeros(self.setup.cells))  # fmt: skip
            return t_next, x, ld
        outs = self._chunk(x, ld, t, t_next)
        rates = np.array([om for _, _, om in outs])
        hit = np.any((rates <= self.threshold) & (ld.flow > 0), axis=1)
        k_jam = int(np.argmax(hit)) if hit.any() else None
        for tk, xk, om in outs[:k_jam]:
            self._record(tr, tk, seg.level(tk), xk, ld.s, ld.flow, om)
        if k_jam is not None:
            t_a, x_a = (t, x) if k_jam == 0 else outs[k_jam - 1][:2]
            t, x, omega = self._locate_jam(x_a, ld, t_a, outs[k_jam][0])
            self._record(tr, t, seg.level(t), x, ld.s, ld.flow, omega)
            flow = ld.flow.copy()
            flow[(ld.flow > 0) & (omega <= self.threshold * (1 + 1e-6))] = 0.0
        else:
            t, x, omega = outs[-1]
            flow = ld.flow
            if t_unjam is not None and t == t_unjam:
                tau = abs(seg.level(t)) * self.setup.tau_scale * (1 + 2 * UNJAM_MARGIN)
                flow = np.maximum(ld.flow, self._would_flow(x, tau, ld.s, ld.flow))
        if not np.array_equal(flow, ld.flow):
            self._note_changes(tr, t, ld.flow, flow)
            self._record(tr, t, seg.level(t), x, ld.s, flow, omega)
            ld = replace(ld, flow=flow)
        return t, x, ld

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
        """First time in (ta, tb] at which a flowing cell's rate reaches the threshold."""

        def f(t):
            if t <= ta:
                return 1.0
            try:
                _, om = self._step(x, ld, ta, t)
            except _StepFailed:
                # IDAS fails only past the jamming point (beta > 1 reaches u = 0 in finite
                # time): treat as "jammed by then" so that the bracket shrinks towards ta
                return -1.0
            return np.min(om[ld.flow > 0]) / self.threshold - 1.0

        tj = illinois(f, ta, tb, xtol=1e-12 * max(1.0, tb), rtol=0.0)
        xj, om = self._step(x, ld, ta, tj)
        return tj, xj, om

    def _note_changes(self, tr, t, old, new):
        jam = np.nonzero((old > 0) & (new == 0))[0]
        unjam = np.nonzero((old == 0) & (new > 0))[0]
        if len(jam):
            tr.events.append((t, "jam", jam.tolist()))
        if len(unjam):
            tr.events.append((t, "unjam", unjam.tolist()))

    def _record(self, tr, t, level, x, s, flow, omega=None):
        if omega is None:
            S = self.setup
            omega = self._closed(x, np.where(flow > 0, abs(level) * S.tau_scale, 0.0), s)[2]
        tr.t.append(t)
        tr.level.append(level)
        tr.x.append(x.copy())
        tr.omega.append(np.asarray(omega, float) * (flow > 0))
        tr.sign.append(s)


class _StepFailed(Exception):
    pass


def run_timed(setup: Setup, schedule: Schedule, progress=None):
    """Run and time one case: ``(Trajectory, wall seconds)``."""
    t0 = time.perf_counter()
    tr = Simulator(setup).run(schedule, progress)
    return tr, time.perf_counter() - t0
