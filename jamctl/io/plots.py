"""Every figure jamctl draws: built on ``matplotlib.figure.Figure`` (no pyplot state, no backend
forced), so a figure shows inline in a notebook and saves the same from the CLI.

Conventions: titles wrap (never cut), axes name what was measured and its units, distinct series
get distinct colours *and* line styles, layout is constrained so ticks and labels do not overlap.
"""

from __future__ import annotations

import textwrap
from itertools import cycle
from pathlib import Path

import numpy as np

#: Line styles cycled with the colours, so series differ in print and for colour-blind readers.
LINESTYLES = ("-", "--", "-.", ":")
DPI = 110


def subplots(nrows: int = 1, ncols: int = 1, figsize=(7.0, 5.0), **kw):
    """A new ``Figure`` with an axes grid (``Figure.subplots`` keywords), constrained layout."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    return fig, fig.subplots(nrows, ncols, **kw)


def wrap(text: str, width: int = 80) -> str:
    """A title wrapped onto lines of at most ``width`` characters (never truncated)."""
    return "\n".join(textwrap.wrap(text, width)) or text


def styles():
    """Endless ``dict(color=..., ls=...)``: colour and line style both change per series."""
    colours = [f"C{k}" for k in range(10)]
    return ({"color": c, "ls": ls} for c, ls in zip(cycle(colours), cycle(LINESTYLES)))


def save(fig, path: str | Path) -> Path:
    """Write ``fig`` as PNG to ``path``."""
    fig.savefig(path, dpi=DPI)
    return Path(path)


def rate_strain(cases, title: str):
    """Fig. 4-like: overall shear rate and strain against t_hat, one styled line per case.

    ``cases``: objects with ``label``, ``t_hat``, ``shear_rate``, ``gamma`` (CaseResult)."""
    fig, (ax1, ax2) = subplots(2, 1, figsize=(7, 6), sharex=True)
    for case, st in zip(cases, styles()):
        ax1.plot(
            case.t_hat, case.shear_rate, label=rf"$|\tau_b|$ = {case.label} $\tau_{{cr}}^s$", **st
        )
        ax2.plot(case.t_hat, case.gamma, **st)
    ax1.set_ylabel(r"overall shear rate $d\gamma/d\hat t$")
    ax2.set_ylabel(r"shear strain $\gamma$")
    ax2.set_xlabel(r"time $\hat t = t\sqrt{\sigma_n/\rho_s}/H$")
    ax1.axhline(0, color="k", lw=0.5)
    ax1.legend(fontsize=8)
    ax1.set_title(wrap(title), fontsize=9)
    return fig


def fields(case, title: str):
    """Shear rate and A_p over (t_hat, y/H) of a layered case (rows after t_hat = 0)."""
    fig, axes = subplots(2, 1, figsize=(7, 6), sharex=True)
    keep = np.arange(len(case.t_hat)) > 0  # row 0 is the pre-reversal steady state
    for ax, data, lab in (
        (axes[0], case.field_shear_rate, r"local shear rate $d\gamma/d\hat t$"),
        (axes[1], case.field_A_p, r"shear ordering $A_p$"),
    ):
        m = ax.pcolormesh(case.t_hat[keep], case.y, data[keep].T, shading="nearest")
        fig.colorbar(m, ax=ax, label=lab)
        ax.set_ylabel("height y / H")
    axes[1].set_xlabel(r"time $\hat t$")
    axes[0].set_title(wrap(title), fontsize=9)
    return fig
