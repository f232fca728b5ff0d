"""Every figure jamctl draws: built on ``matplotlib.figure.Figure`` (no pyplot state, no backend
forced), so a figure shows inline in a notebook and saves the same from the CLI.

Conventions: titles are built from the parameters actually run (:func:`parameter_title`),
never from a scene's description; titles wrap (never cut), axes name what was measured and its
units in mathtext, distinct series get distinct colours *and* line styles, an ordered parameter
(r_g) gets an ordered colormap, and layout is constrained so ticks and labels do not overlap.
One house style (:data:`STYLE`) is applied to jamctl's own figures only, through
``matplotlib.rc_context`` while they are drawn: the user's rcParams are never changed.
"""

from __future__ import annotations

import textwrap
from itertools import cycle
from pathlib import Path

import numpy as np

#: Line styles cycled with the colours, so series differ in print and for colour-blind readers.
LINESTYLES = ("-", "--", "-.", ":")
DPI = 110
#: jamctl's house style (applied only while jamctl draws; see the module doc).
STYLE = {
    "font.size": 9.0,
    "axes.titlesize": 9.0,
    "axes.labelsize": 9.0,
    "legend.fontsize": 8.0,
    "legend.frameon": False,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "lines.linewidth": 1.4,
    "mathtext.fontset": "dejavusans",
}
#: The Eq. (5) constants as printed (a title names those that differ).
_PRINTED = {"lambda_k": 5.5, "psi_c": 0.85, "psi_k": 4.0, "eta_c": 0.746, "eta_k": 4.266}
#: Mathtext symbols of the scene keys (titles, legends, fitted values).
SYMBOLS = {"lambda_k": r"\lambda_k", "psi_c": r"\psi_c", "psi_k": r"\psi_k", "eta_c": r"\eta_c",
           "eta_k": r"\eta_k", "mu_s": r"\mu_s", "mu_1": r"\mu_1", "beta": r"\beta",
           "lam": r"\lambda", "psi": r"\psi", "eta": r"\eta", "H_over_d": "H/d"}  # fmt: skip
_DEFAULTS = {"mu_s": 0.38, "mu_1": 45.2, "beta": 1.0}


def pressure_words(coupling: bool) -> str:
    """The pressure reading in words (mathtext)."""
    return r"$p$ from $\sigma_{yy} = -\sigma_n$" if coupling else r"$p = \sigma_n$"


def parameter_title(P, flow: bool = True) -> str:
    """A title from the parameters run (a mapping with the scene's keys): r_g, the pressure
    reading, and every constant that differs from its default (mu(I) ones only for ``flow``)."""
    parts = [rf"$r_g$ = {P['rg']:g}"] if "rg" in P else []
    keys = [*_PRINTED, "lam", "psi", "eta", "mu_s", *(("mu_1", "beta") if flow else ())]
    for k in keys:
        val = P.get(k)
        default = _PRINTED.get(k, _DEFAULTS.get(k))
        if val is not None and val != default:
            parts.append(rf"${SYMBOLS[k]}$ = {val:g}")
    if "normal_stress_coupling" in P:
        parts.append(pressure_words(P["normal_stress_coupling"]))
    if P.get("rate_magnitude", "letter") != "letter":
        parts.append(r"$D' = \sqrt{D':D'}$")
    return ", ".join(parts)


def case_words(label: str) -> str:
    """A simulated case in a legend or title: a level case (``loading.levels``, labelled by
    its level) as the traction it holds, a named ``[[cases]]`` schedule by its name."""
    try:
        float(label)
    except (TypeError, ValueError):
        return str(label)
    return rf"$|\tau_b|$ = {label} $\tau_{{cr}}^s$"


def subplots(nrows: int = 1, ncols: int = 1, figsize=(7.0, 5.0), **kw):
    """A new ``Figure`` with an axes grid (``Figure.subplots`` keywords), constrained layout,
    in the house style."""
    from matplotlib import rc_context
    from matplotlib.figure import Figure

    with rc_context(STYLE):
        fig = Figure(figsize=figsize, layout="constrained")
        return fig, fig.subplots(nrows, ncols, **kw)


def styled(draw):
    """Decorator: ``draw`` runs in the house style (its artists take it; rcParams unchanged)."""
    from functools import wraps

    @wraps(draw)
    def run(*a, **kw):
        from matplotlib import rc_context

        with rc_context(STYLE):
            return draw(*a, **kw)

    return run


def ordered_colours(values):
    """Colours of an ordered parameter (viridis over the range of ``values``)."""
    from matplotlib import colormaps

    v = np.asarray(values, float)
    lo, hi = float(v.min()), float(v.max())
    span = hi - lo if hi > lo else 1.0
    return [colormaps["viridis"](0.9 * (x - lo) / span) for x in v]


def wrap(text: str, width: int = 80) -> str:
    """A title wrapped onto lines of at most ``width`` characters (never truncated, never
    broken inside mathtext ``$...$``)."""
    parts = text.split("$")
    glued = "$".join(p.replace(" ", "\x00") if k % 2 else p for k, p in enumerate(parts))
    return ("\n".join(textwrap.wrap(glued, width)) or glued).replace("\x00", " ")


def styles():
    """Endless ``dict(color=..., ls=...)``: colour and line style both change per series."""
    colours = [f"C{k}" for k in range(10)]
    return ({"color": c, "ls": ls} for c, ls in zip(cycle(colours), cycle(LINESTYLES)))


def save(fig, path: str | Path) -> Path:
    """Write ``fig`` as PNG to ``path``."""
    fig.savefig(path, dpi=DPI)
    return Path(path)


@styled
def rate_strain(cases, title: str):
    """Fig. 4-like: overall shear rate and strain against t_hat, one styled line per case, from
    t_hat = 0 (the pre-reversal steady row is left out: it is the rate in the other direction),
    jams (x) and reversals (dotted) marked.

    ``cases``: objects with ``label``, ``t_hat``, ``shear_rate``, ``gamma`` and ``summary``
    (CaseResult)."""
    fig, (ax1, ax2) = subplots(2, 1, figsize=(7, 6), sharex=True)
    reversals = set()
    for case, st in zip(cases, styles()):
        t_all = np.asarray(case.t_hat, float)
        keep = np.ones(len(t_all), bool)
        if len(t_all) > 1 and t_all[0] == t_all[1]:  # the row before the first reversal
            keep[0] = False
        t = t_all[keep]
        ax1.plot(t, np.asarray(case.shear_rate)[keep], label=case_words(case.label), **st)
        ax2.plot(t, np.asarray(case.gamma)[keep], **st)
        events = (getattr(case, "summary", None) or {}).get("events", [])
        for ev in events:
            if ev.get("kind") == "jam" and ev.get("t_hat") is not None:
                g = float(np.interp(ev["t_hat"], case.t_hat, case.gamma))
                ax2.plot([ev["t_hat"]], [g], "x", color=st["color"], ms=7)
        level = getattr(case, "level", None)
        if level is not None:  # a reversal: the traction changes sign
            lv = np.sign(np.asarray(level, float))
            flips = np.nonzero(lv[1:] * lv[:-1] < 0)[0]
            reversals |= {float(case.t_hat[k + 1]) for k in flips}
    for tr in sorted(reversals):
        for ax in (ax1, ax2):
            ax.axvline(tr, color="0.5", ls=":", lw=0.8)
    ax1.set_ylabel(r"overall shear rate $d\gamma/d\hat t$")
    ax2.set_ylabel(r"shear strain $\gamma$")
    ax2.set_xlabel(r"time $\hat t = t\sqrt{\sigma_n/\rho_s}/H$")
    ax1.axhline(0, color="k", lw=0.5)
    ax1.legend(fontsize=8, loc="best")
    ax1.set_title(wrap(title), fontsize=9)
    if any(ln.get_marker() == "x" for ln in ax2.get_lines()):
        ax2.plot([], [], "kx", label="jammed (stress margin)")
    if reversals:
        ax2.plot([], [], color="0.5", ls=":", label="traction reversed")
    if ax2.get_legend_handles_labels()[0]:
        ax2.legend(fontsize=8, loc="best")
    return fig


@styled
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


#: The protocol baselines in words (their keys in protocol.json are identifiers).
BASELINE_WORDS = {
    "constant_just_safe": "just-safe constant",
    "constant_on_time": "on-time constant",
}


@styled
def protocol(times, levels, baseline_levels: dict, t, rate, margin, margin_min: float, title: str):
    """A designed traction schedule, its verification's shear rate and tau_cr/|tau_b| with the
    margin bound (``margin`` = |tau_b|/tau_cr - 1 along the simulated path)."""
    fig, ax = subplots(3, 1, figsize=(7, 8), sharex=True)
    ax[0].plot(times, levels, "o-", ms=3, color="C0", label="designed schedule")
    for (k, lv), st in zip(baseline_levels.items(), styles()):
        name = BASELINE_WORDS.get(k, k.replace("_", " "))
        ax[0].axhline(lv, lw=0.8, color=st["color"], ls="--", label=f"{name} ({lv:.3f})")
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


@styled
def phase_map(rg, levels, gamma_cr, tau_max, coupling: bool, title: str | None = None):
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
            "a reversal jams below the red line (coloured by the strain at jamming) and flows "
            f"above; {title or pressure_words(coupling)}",
            90,
        ),
        fontsize=9,
    )
    ax.legend(fontsize=8)
    return fig


@styled
def preshear(rg, gamma0, threshold, title: str):
    """The jamming threshold after a pre-shear gamma_0 from isotropy, over (r_g, gamma_0);
    ``title``: the parameters run (:func:`parameter_title`)."""
    fig, ax = subplots(figsize=(7, 5))
    m = ax.pcolormesh(rg, gamma0, threshold, shading="nearest", cmap="magma")
    fig.colorbar(m, ax=ax, label=r"jamming threshold $\tau_{cr}^{max}/\tau_{cr}^s$")
    ax.set_xlabel(r"aspect ratio $r_g$")
    ax.set_ylabel(r"pre-shear $\gamma_0$ from isotropy")
    ax.set_title(wrap(f"the jamming threshold after a pre-shear from isotropy; {title}", 90),
                 fontsize=9)  # fmt: skip
    return fig


@styled
def control(steps: list[dict], margin_min: float, title: str):
    """A closed loop, one point per sample: the applied traction, the shear rate (measured,
    estimated, true), A_p (estimated, the EKF beside an MHE, true) and the margin
    ``|tau_b|/tau_cr - 1`` (estimated and true) against the required margin."""
    t = np.array([r["t_hat"] for r in steps])

    def col(key):
        return np.array([np.nan if r.get(key) is None else r[key] for r in steps], float)

    fig, ax = subplots(4, 1, figsize=(7.5, 10), sharex=True)
    ax[0].plot(t, col("level"), "o-", ms=3, color="C0", label="applied (closed loop)")
    ax[0].set_ylabel(r"traction $|\tau_b|/\tau_{cr}^s$ (model)")
    ax[0].legend(fontsize=7)
    ax[1].plot(t, col("rate_measured"), "x", ms=4, color="C7", label="measured")
    ax[1].plot(t, col("rate_estimated"), "o-", ms=3, color="C0", label="estimated")
    ax[1].plot(t, col("rate_true"), "--", color="C3", label="true (plant)")
    ax[1].set_ylabel(r"shear rate $d\gamma/d\hat t$")
    ax[1].legend(fontsize=7)
    ax[2].plot(t, col("A_p_estimated"), "o-", ms=3, color="C0", label="estimated")
    if any(r.get("A_p_ekf") is not None for r in steps):
        ax[2].plot(t, col("A_p_ekf"), "s:", ms=2, color="C2", label="EKF (baseline)")
    ax[2].plot(t, col("A_p_true"), "--", color="C3", label="true (plant, layer mean)")
    ax[2].set_ylabel(r"$A_p = A_{xx} + A_{yy}$")
    ax[2].legend(fontsize=7)
    ax[3].plot(t, col("margin_estimated"), "o-", ms=3, color="C0", label="estimated")
    ax[3].plot(t, col("margin_true"), "--", color="C3", label="true (plant)")
    ax[3].axhline(margin_min, color="k", ls=":", lw=0.8, label=f"required {margin_min:g}")
    ax[3].axhline(0.0, color="k", lw=0.6)
    ax[3].set_ylabel(r"margin $|\tau_b|/\tau_{cr} - 1$")
    ax[3].set_xlabel(r"time $\hat t$ (one point per sample)")
    ax[3].legend(fontsize=7)
    ax[0].set_title(wrap(title, 90), fontsize=9)
    return fig
