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


def protocol(times, levels, baseline_levels: dict, t, rate, margin, margin_min: float, title: str):
    """A designed traction schedule, its verification's shear rate and tau_cr/|tau_b| with the
    margin bound (``margin`` = |tau_b|/tau_cr - 1 along the simulated path)."""
    fig, ax = subplots(3, 1, figsize=(7, 8), sharex=True)
    ax[0].plot(times, levels, "o-", ms=3, color="C0", label="designed schedule")
    for (k, lv), st in zip(baseline_levels.items(), styles()):
        ax[0].axhline(lv, lw=0.8, color=st["color"], ls="--", label=f"{k} ({lv:.3f})")
    ax[0].set_ylabel(r"traction $|\tau_b|/\tau_{cr}^s$")
    ax[0].legend(fontsize=7)
    ax[1].plot(t, rate, color="C0")
    ax[1].set_ylabel(r"shear rate $d\gamma/d\hat t$ (verification)")
    ax[2].plot(t, 1 / (1 + np.asarray(margin)), color="C0", label="simulated")
    ax[2].axhline(1 / (1 + margin_min), color="C3", ls=":", label="margin bound")
    ax[2].set_ylabel(r"$\tau_{cr}/|\tau_b|$")
    ax[2].set_xlabel(r"time $\hat t$")
    ax[2].legend(fontsize=7)
    ax[0].set_title(wrap(title), fontsize=9)
    return fig


def phase_map(rg, levels, gamma_cr, tau_max, coupling: bool):
    """Jam/flow over (r_g, level): gamma_cr coloured where a reversal jams, the boundary
    tau_cr^max/tau_cr^s as a line. ``gamma_cr``: (levels, r_g), NaN where it flows."""
    fig, ax = subplots(figsize=(7, 5))
    m = ax.pcolormesh(rg, levels, gamma_cr, shading="nearest", cmap="viridis")
    fig.colorbar(m, ax=ax, label=r"$\gamma_{cr}$ (strain at jamming)")
    ax.plot(rg, tau_max, "r-", lw=2, label=r"$\tau_{cr}^{max}/\tau_{cr}^s$ (continuation)")
    ax.set_xlabel(r"aspect ratio $r_g$")
    ax.set_ylabel(r"traction $|\tau_b|/\tau_{cr}^s$")
    ax.set_title(
        wrap(
            "jams below the red line (coloured), flows above; normal_stress_coupling = "
            f"{str(coupling).lower()}"
        ),
        fontsize=9,
    )
    ax.legend(fontsize=8)
    return fig


def preshear(rg, gamma0, threshold):
    """The jamming threshold after a pre-shear gamma_0 from isotropy, over (r_g, gamma_0)."""
    fig, ax = subplots(figsize=(7, 5))
    m = ax.pcolormesh(rg, gamma0, threshold, shading="nearest", cmap="magma")
    fig.colorbar(m, ax=ax, label=r"jamming threshold $\tau_{cr}^{max}/\tau_{cr}^s$")
    ax.set_xlabel(r"aspect ratio $r_g$")
    ax.set_ylabel(r"pre-shear $\gamma_0$ from isotropy")
    return fig
