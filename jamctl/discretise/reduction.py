"""Pick the least model that is exact for a scene, and build its numeric setup.

* **homogeneous** (one cell) when the initial orientation and the parameters are uniform across
  the layer: with zero-flux faces (Eq. 4) a uniform layer stays uniform, so this is exact;
* **layered** (N cells with orientational diffusion) when they vary across it;
* **planar** orientation (3 unknowns) when ``A_xz = A_yz = 0`` initially (they then stay zero),
  **full** (6 unknowns) otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jamctl.discretise import layer as dae
from jamctl.discretise.setup import Setup
from jamctl.io.scene import Scene, SceneError
from jamctl.model import equations as model
from jamctl.model import strain


@dataclass
class Choice:
    model: str  # homogeneous | layered
    orientation: str  # planar | full
    reason: str


def cell_centres(cells: int) -> np.ndarray:
    """Cell centres ``y/H`` of N equal finite volumes on [-1, 1]."""
    return -1.0 + (np.arange(cells) + 0.5) * 2.0 / cells


def _band_profile(scene: Scene, y: np.ndarray) -> np.ndarray:
    """Gaussian band weight in [0, 1]: ``exp(-((y - c)/w)^2)`` (0 everywhere if w = 0)."""
    I = scene.initial
    if I["band_width"] == 0:
        return np.zeros_like(y)
    with np.errstate(over="ignore", under="ignore"):  # a narrow band: exp(-inf) = 0
        w = np.exp(-(((y - I["band_center"]) / I["band_width"]) ** 2))
    if w.max() < np.exp(-1) * (1 - 1e-9):  # no cell centre within one half-width of the band's
        raise SceneError(  # centre: the grid does not see the band (a weight of 0 at 1e-8)
            f"{scene.path}: initial.band_width: {I['band_width']:g} is narrower than the grid "
            f"resolves (no cell centre within it; the largest cell weight is {w.max():.2g} with "
            f"cells = {len(y)}); allowed: half a cell ({1 / len(y):.3g}) or more, or more cells"
        )
    return w


def is_uniform(scene: Scene) -> bool:
    I, P = scene.initial, scene.parameters
    if I["band_width"] == 0:
        return True
    rg_band = I["band_rg"] if I["band_rg"] is not None else P["rg"]
    return I["band_disorder"] == 0 and rg_band == P["rg"]


def pre_sign(scene: Scene) -> float:
    """Direction of the steady pre-shear (all cases of a scene share it)."""
    signs = {np.sign(c.schedule.pre) for c in scene.cases} or {-1.0}
    if len(signs) > 1:
        raise SceneError(f"{scene.path}: cases.pre: all cases must pre-shear in one direction")
    return float(signs.pop())


def initial_orientation(scene: Scene, y: np.ndarray, s_pre: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-cell initial ``A`` (3x3 each) and ``rg`` at cell centres ``y``."""
    I, P = scene.initial, scene.parameters
    w = _band_profile(scene, y)
    rg_band = I["band_rg"] if I["band_rg"] is not None else P["rg"]
    rgs = P["rg"] + (rg_band - P["rg"]) * w
    if I["state"] == "steady":  # one Newton solve per distinct shape (cached in strain)
        shape = scene.parameters.shape_vector()
        base = {
            r: model.matrices(strain.steady_state(float(r), s_pre, shape=shape), "planar")
            for r in set(rgs)
        }
        A = np.array([base[r] for r in rgs])
    elif I["state"] == "isotropic":
        A = np.broadcast_to(np.eye(3) / 3.0, (len(y), 3, 3))
    else:
        A = np.broadcast_to(np.array(I["A"], float), (len(y), 3, 3))
    d = (I["band_disorder"] * w)[:, None, None]
    return (1 - d) * A + d * np.eye(3) / 3.0, rgs


def choose(
    scene: Scene, force_model: str | None = None, force_orientation: str | None = None
) -> Choice:
    """The least exact model for the scene, or the forced one (refused if it is not exact)."""
    from jamctl.io.settings import MODELS, ORIENTATIONS
    from jamctl.io.validate import choice

    if force_model is not None:
        choice("model", force_model, MODELS)
    if force_orientation is not None:
        choice("orientation", force_orientation, ORIENTATIONS)
    uniform = is_uniform(scene)
    want_model = force_model or scene.solver["model"]
    if want_model == "auto":
        mdl = "homogeneous" if uniform else "layered"
        why = (
            "uniform initial orientation and parameters: a uniform layer stays uniform "
            "(zero-flux faces), so one cell is exact"
            if uniform
            else "the initial orientation or the parameters vary across the layer"
        )
    elif want_model == "homogeneous" and not uniform:
        raise SceneError(
            f"{scene.path}: solver.model: 'homogeneous' is not exact for this scene "
            "(the layer is not uniform); allowed: auto, layered"
        )
    else:
        mdl = want_model
        why = f"forced ({want_model})"
    y = cell_centres(1 if mdl == "homogeneous" else scene.parameters["cells"])
    A0, _ = initial_orientation(scene, y, pre_sign(scene))
    planar = bool(np.all(np.abs(A0[:, 0, 2]) < 1e-15) and np.all(np.abs(A0[:, 1, 2]) < 1e-15))
    want_or = force_orientation or scene.solver["orientation"]
    if want_or == "auto":
        ori = "planar" if planar else "full"
        why += "; " + (
            "A_xz = A_yz = 0 initially, so 3 orientation unknowns are exact"
            if planar
            else "out-of-plane orientation present: 6 unknowns"
        )
    elif want_or == "planar" and not planar:
        raise SceneError(
            f"{scene.path}: solver.orientation: 'planar' is not exact for this "
            "scene (A_xz or A_yz is non-zero); allowed: auto, full"
        )
    else:
        ori = want_or
        why += f"; orientation forced ({want_or})"
    return Choice(model=mdl, orientation=ori, reason=why)


def reference_state(scene: Scene, s_pre: float):
    """Bulk steady state before the reversal: ``(a, tau_cr^s)`` (planar vector, sigma_n units).

    Found by Newton (no long integration) and checked for stability: all eigenvalues of dF/dA
    must have a negative real part, else the run stops with a SolverError.
    """
    P = scene.parameters
    shape = P.shape_vector()
    a = strain.steady_state(P["rg"], s_pre, shape=shape)
    eig = strain.stability(a, P["rg"], s_pre, shape=shape)
    if not np.all(eig.real < 0):
        raise strain.SolverError(
            f"steady state at rg={P['rg']} is not stable (eigenvalues {np.round(eig, 6).tolist()})"
        )
    tau_s = strain.critical_shear(
        a, s_pre, P["rg"], P["mu_s"], P["normal_stress_coupling"], shape=shape
    )
    return a, tau_s


def build_setup(scene: Scene, choice: Choice, pre_level: float) -> Setup:
    """Numeric :class:`Setup` for one case (pre-shear level ``pre_level``)."""
    P, S = scene.parameters, scene.solver
    s_pre = float(np.sign(pre_level))
    cells = 1 if choice.model == "homogeneous" else P["cells"]
    y = cell_centres(cells)
    A0, rgs = initial_orientation(scene, y, s_pre)
    a0 = model.vectors(A0, choice.orientation)
    a_ref, tau_s = reference_state(scene, s_pre)
    _, _, omega_ref = dae.closed_form_cell(
        a_ref,
        abs(pre_level) * tau_s,
        s_pre,
        P["rg"],
        P["mu_s"],
        P["mu_1"],
        P["beta"],
        P["H_over_d"],
        P["normal_stress_coupling"],
        "planar",
        P.shape_vector(),
    )
    if omega_ref <= 0:
        raise SceneError(
            f"{scene.path}: cases.pre: |pre| = {abs(pre_level)} does not make the "
            "steady state flow; allowed: |pre| > 1"
        )
    return Setup(
        cells=cells,
        reduction=choice.orientation,
        a0=a0,
        rg=rgs,
        mu_s=P["mu_s"],
        mu_1=P["mu_1"],
        beta=P["beta"],
        H_over_d=P["H_over_d"],
        alpha=P["alpha"],
        coupling=P["normal_stress_coupling"],
        tau_scale=tau_s,
        omega_ref=omega_ref,
        jam_criterion=S["jam_criterion"],
        jam_margin=S["jam_margin"],
        jam_rate_fraction=S["jam_rate_fraction"],
        reltol=S["reltol"],
        abstol=S["abstol"],
        output_dt=S["output_dt"],
        shape=tuple(P.shape_vector()),
        sensitivities=S["sensitivities"],
        steady_start=scene.initial["state"] == "steady",
    )
