"""Traction schedules ``tau_b(t_hat)/tau_cr^s``: constant, steps, reversals, linear ramps.

A schedule is a list of points ``(t_hat, level)``, linear between consecutive points; a repeated
time is a jump (a step or a reversal). ``pre`` is the level of the steady shear before
``t_hat = 0``. Every discontinuity (and every zero crossing of a ramp, where the traction
direction changes) is a boundary of the integration: nothing is smoothed over.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Segment:
    """``[t0, t1]`` with the level linear from ``v0`` (at t0+) to ``v1`` (at t1-), one sign."""

    t0: float
    t1: float
    v0: float
    v1: float

    @property
    def sign(self) -> float:
        v = self.v0 if self.v0 != 0 else self.v1
        return 1.0 if v > 0 else (-1.0 if v < 0 else 0.0)

    def level(self, t: float) -> float:
        if self.t1 == self.t0:
            return self.v0
        return self.v0 + (self.v1 - self.v0) * (t - self.t0) / (self.t1 - self.t0)


@dataclass(frozen=True)
class Schedule:
    """Piecewise-linear traction levels after a steady pre-shear at level ``pre``."""

    pre: float
    points: tuple[tuple[float, float], ...]

    def __post_init__(self):
        if self.pre == 0:
            raise ValueError("pre must be non-zero: the layer starts in steady shear")
        ts = [t for t, _ in self.points]
        if not ts or ts[0] < 0 or any(b < a for a, b in zip(ts, ts[1:])):
            raise ValueError("schedule times must start at t >= 0 and be non-decreasing")
        if any(ts[i] == ts[i + 2] for i in range(len(ts) - 2)):
            raise ValueError("at most two points may share a time (one jump)")

    @classmethod
    def reversals(cls, level: float, times: list[float], t_end: float) -> Schedule:
        """Reversals of a traction of magnitude ``level`` at each time in ``times``.

        The pre-shear is at ``-level``; at ``times[0]`` the traction jumps to ``+level``, at
        each later time it flips sign again; it is held until ``t_end``.
        """
        pts, v = [], -level
        for t in times:
            pts += [(t, v), (t, -v)] if pts or t > 0 else [(t, -v)]
            v = -v
        pts.append((t_end, v))
        if pts[0][0] > 0:
            pts.insert(0, (0.0, -level))
        return cls(pre=-level, points=tuple(pts))

    @property
    def t_end(self) -> float:
        return self.points[-1][0]

    def first_level(self) -> float:
        """The level just after t = 0 (the first reversal's traction when it reverses at 0)."""
        for t, v in self.points:
            if v != self.pre or t > 0:
                return v
        return self.points[0][1]

    def first_hold(self) -> tuple[float, float] | None:
        """``(level, until)``: the level held constant from t = 0 and the time it stops being
        held (the next change of the traction, or ``t_end``); None if it is not constant at
        first (a ramp)."""
        segs = [sg for sg in self.segments() if sg.t1 > 0]
        if not segs or segs[0].v0 != segs[0].v1:
            return None
        level, until = segs[0].v0, segs[0].t1
        for sg in segs[1:]:
            if sg.v0 != level or sg.v1 != level:
                break
            until = sg.t1
        return level, until

    def segments(self) -> list[Segment]:
        """Integration segments (non-zero duration), split where a ramp crosses zero."""
        pts = list(self.points)
        if pts[0][0] > 0:
            pts.insert(0, (0.0, self.pre))
        out = []
        for (ta, va), (tb, vb) in zip(pts, pts[1:]):
            if tb != ta:
                out += ramp(ta, tb, va, vb)
        return out


def ramp(ta: float, tb: float, va: float, vb: float) -> list[Segment]:
    """The level linear from ``va`` at ``ta`` to ``vb`` at ``tb`` as integration segments: one,
    or two where the direction changes inside it (split at the zero)."""
    if va * vb < 0:
        tz = ta + (tb - ta) * va / (va - vb)
        return [Segment(ta, tz, va, 0.0), Segment(tz, tb, 0.0, vb)]
    return [Segment(ta, tb, va, vb)]
