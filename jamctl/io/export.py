"""Export the model's functions and exact Jacobians: CasADi files, C code, a manifest, a check.

Everything exported is built from :mod:`jamctl.model` / :mod:`jamctl.dae` / :mod:`jamctl.strain`
(nothing is re-derived here). Inputs and outputs are named; ``manifest.json`` lists every
function with shapes, meaning and units.

Non-smooth points: at ``L = 0`` / ``D = 0`` (jammed) the rate magnitude and the stress direction
are not differentiable; the exported Jacobians return the zero subgradient there (finite, never
NaN). ``I^beta`` at ``I = 0`` likewise returns derivative 0 for beta < 1.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np

from jamctl import __version__, provenance
from jamctl.discretise import layer as dae
from jamctl.discretise.reduction import Choice
from jamctl.model import equations as model
from jamctl.model import strain

FORMATS = ("casadi", "c")
#: The Eq. (5) shape vector at the end of every params vector: names and the printed values
#: (used for the samples of the check).
SHAPE_NAMES = list(model.SHAPE_VECTOR)
SHAPE = list(model.DEFAULT_SHAPE)


# --------------------------------------------------------------------------------------------
# the exported functions
# --------------------------------------------------------------------------------------------
def _entry(f: ca.Function, doc: str, jac_of: str | None = None, spec=()) -> dict:
    """An exported function; ``spec`` lists ``(jac output, base output, base input)``."""
    return {"f": f, "doc": doc, "jac_of": jac_of, "spec": list(spec)}


def _with_jacobians(name, inputs, in_names, outputs, out_names, wrt, doc):
    """A function plus its Jacobian function (outputs d<out>_d<in> for every ``wrt`` input)."""
    f = ca.Function(name, inputs, outputs, in_names, out_names)
    jo, jn, spec = [], [], []
    for k, (o, on) in enumerate(zip(outputs, out_names)):
        for i in wrt:
            jo.append(ca.jacobian(o, inputs[i]))
            jn.append(f"d{on}_d{in_names[i]}")
            spec.append((jn[-1], k, i))
    J = ca.Function(f"{name}_jac", inputs, jo, in_names, jn)
    return [
        _entry(f, doc),
        _entry(J, f"Jacobians of {name}: d(vec out)/d(vec in), column-major vec", name, spec),
    ]


def local_functions() -> list[tuple[ca.Function, str]]:
    """Constitutive laws in general 3-D (Eqs. 1, 2, 7) with Jacobians."""
    A = ca.SX.sym("A", 3, 3)
    L = ca.SX.sym("L", 3, 3)
    D = ca.SX.sym("D", 3, 3)
    p = ca.SX.sym("p")
    s = ca.SX.sym("s")
    sig_n = ca.SX.sym("sigma_n")
    K = model.SHAPE_SIZE
    g = ca.SX.sym("g", 1 + K)  # rg, shape vector
    lam, psi, _ = model.shape_functions(g[0], g[1:])
    out = _with_jacobians(
        "A_dot",
        [A, L, g],
        ["A", "L", "params"],
        [model.orientation_rate(A, L, lam, psi)],
        ["A_dot"],
        [0, 1, 2],
        "Eq. (2) without diffusion: A_dot(A, L), Jeffery sign W A - A W; params = [rg, "
        "*shape] (shape: the Eq. (5) vector, manifest)",
    )
    q = ca.SX.sym("q", 6 + K)  # rg, mu_s, mu_1, beta, d, rho_s, shape vector
    I = model.inertia_number(model.rate_magnitude(D), p, q[4], q[5])
    mu = model.friction(I, q[1], q[2], q[3])
    _, _, eta_q = model.shape_functions(q[0], q[6:])
    out += _with_jacobians(
        "stress",
        [A, D, p, q],
        ["A", "D", "p", "params"],
        [model.stress(A, D, p, mu, eta_q)],
        ["sigma"],
        [0, 1, 2, 3],
        "Eq. (1): Cauchy stress (units of p); params = [rg, mu_s, mu_1, beta, d, rho_s, *shape] "
        "(SI)",
    )
    c = ca.SX.sym("c", 3 + K)  # rg, mu_s, coupling, shape vector
    a = model.from_matrix(A, "full")
    tau = model.critical_shear(a, s, c[0], c[1], c[2], "full", c[3:]) * sig_n
    out += _with_jacobians(
        "tau_cr",
        [A, s, sig_n, c],
        ["A", "s", "sigma_n", "params"],
        [tau],
        ["tau_cr"],
        [0, 2, 3],
        "Eq. (7): critical shear (units of sigma_n times sigma_n); s = traction direction; "
        "params = [rg, mu_s, normal_stress_coupling, *shape]",
    )
    return out


def dae_functions(cells: int, reduction: str, beta: float):
    """The discretised layer DAE of a scene: residual and its Jacobians (sparse)."""
    L = dae.layer_dae(cells, reduction, beta)
    x, z, P = L.dae["x"], L.dae["z"], L.dae["p"]
    t = ca.SX.sym("t")
    tau = ca.SX.sym("tau_b", 2)  # [|tau_b|/sigma_n, s]
    # flow_i, rg_i, mu_s, mu_1, H/d, alpha, coupling, shape vector
    n0 = 2 * cells + dae.N_GLOBAL
    prm = ca.SX.sym("params", n0 + model.SHAPE_SIZE)
    flow, rg, glob, k = prm[:cells], prm[cells : 2 * cells], prm[2 * cells : n0], prm[n0:]
    factors = model.shape_functions(rg, k)  # the DAE takes Eq. (5) factors per cell
    glob = ca.vertcat(glob[:3], glob[3] * k[-1], glob[4])  # alpha times the rate factor
    subs = ca.vertcat(
        1.0,
        tau[0],
        tau[0],
        tau[1],
        flow,
        *factors,  # T = 1: d/dt_hat,
        glob,
    )  # constant traction
    F = ca.vertcat(L.dae["ode"], L.dae["alg"], L.dae["quad"])
    F = ca.substitute(F, ca.vertcat(P, L.dae["t"]), ca.vertcat(subs, 0.0))
    ins, names = [x, z, t, tau, prm], ["x", "z", "t", "tau_b", "params"]
    Ff = ca.Function("dae_residual", ins, [F], names, ["F"])
    Jf = ca.Function(
        "dae_jac",
        ins,
        [ca.jacobian(F, x), ca.jacobian(F, z), ca.jacobian(F, prm)],
        names,
        ["dF_dx", "dF_dz", "dF_dparams"],
    )
    doc = (
        "semi-explicit DAE: F = [dx/dt_hat; alg (= 0); d gamma/dt_hat] with x = cell "
        "orientations, z = [p_i, u_i] per cell; tau_b = [|tau_b|/sigma_n, s]; params = "
        "[flow_1..N, rg_1..N, mu_s, mu_1, H_over_d, alpha, coupling, *shape]"
    )
    spec = [("dF_dx", 0, 0), ("dF_dz", 0, 1), ("dF_dparams", 0, 4)]
    return [_entry(Ff, doc), _entry(Jf, "Jacobians of dae_residual (sparse)", "dae_residual", spec)]


def strain_export():
    fn = strain.strain_functions("planar")
    return [
        _entry(
            fn.rate,
            "strain-space model dA/dgamma = F(a, s, q), a = [A_xx, A_yy, A_xy],"
            " q = [rg, mu_s, coupling, *shape]",
        ),
        _entry(fn.jac, "Jacobian dF/da of the strain-space model", "dA_dgamma", [("J", 0, 0)]),
    ]


def all_functions(choice: Choice, cells: int, beta: float):
    return local_functions() + dae_functions(cells, choice.orientation, beta) + strain_export()


# --------------------------------------------------------------------------------------------
# writing, compiling, checking
# --------------------------------------------------------------------------------------------
def _io(f: ca.Function, i: int, kind: str) -> dict:
    sp = f.sparsity_in(i) if kind == "in" else f.sparsity_out(i)
    name = f.name_in(i) if kind == "in" else f.name_out(i)
    return {"name": name, "shape": [sp.size1(), sp.size2()], "nnz": sp.nnz()}


#: How the exported C is compiled (``compile``): the compiler's optimisation level, or not at
#: all. The compiler's time grows faster than the file: for the 2.8 MB of 128 cells, -O2 took
#: 55 s, -O1 36 s and -O0 11 s on a 2-core machine (at 1024 cells -O2 took over 10 min).
COMPILE = ("O2", "O1", "O0", "off")


def compile_c(c_file: Path, so_file: Path, level: str = "O2") -> str | None:
    """Compile with the system C compiler at ``-{level}``; returns the compiler used, or None
    if there is none (or ``level`` is ``off``)."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None or level == "off":
        return None
    from jamctl.io.progress import log

    log.info(f"  compiling {c_file.name} ({c_file.stat().st_size / 1e6:.1f} MB) with "
             f"{Path(cc).name} -{level} (--compile O0 or off for less) ...")  # fmt: skip
    subprocess.run(
        [cc, f"-{level}", "-fPIC", "-shared", str(c_file), "-o", str(so_file), "-lm"],
        check=True,
        capture_output=True,
    )
    return cc


def write_export(
    out: Path, funcs, formats, scene_name: str, choice: Choice, cells: int, params_order: dict,
    level: str = "O2",
) -> dict:  # fmt: skip
    manifest = {
        "jamctl": __version__,
        "casadi": ca.__version__,
        "scene": scene_name,
        "model": choice.model,
        "orientation": choice.orientation,
        "cells": cells,
        "parameter_order": params_order,
        "units": {
            "stress": "units of the normal traction sigma_n (dimensionless) unless the "
            "function says otherwise",
            "time": "t_hat = t sqrt(sigma_n/rho_s)/H (dae_*), strain (strain-space)",
            "L, D": "1/time of the caller (A_dot, stress)",
        },
        "functions": [],
    }
    files = []
    if "casadi" in formats:
        for e in funcs:
            fn = out / f"{e['f'].name()}.casadi"
            e["f"].save(str(fn))
            files.append(fn.name)
    if "c" in formats:
        cg = ca.CodeGenerator("jamctl_model.c", {"with_header": True})
        for e in funcs:
            cg.add(e["f"])
        cg.generate(str(out) + "/")
        shutil.copy(Path(__file__).parent / "examples" / "call_tau_cr.c", out / "call_tau_cr.c")
        files += ["jamctl_model.c", "jamctl_model.h", "call_tau_cr.c"]
        so = out / "jamctl_model.so"
        cc = compile_c(out / "jamctl_model.c", so, level)
        why_not = None if cc else "--compile off" if level == "off" else "no C compiler found"
        manifest["compiled"] = {
            "compiler": cc,
            "library": so.name if cc else None,
            "flags": f"-{level}" if cc else None,
            "why_not": why_not,
        }
        if cc:
            files.append(so.name)
    for e in funcs:
        f = e["f"]
        manifest["functions"].append(
            {
                "name": f.name(),
                "doc": e["doc"],
                "jacobian_of": e["jac_of"],
                "inputs": [_io(f, i, "in") for i in range(f.n_in())],
                "outputs": [_io(f, i, "out") for i in range(f.n_out())],
                "files": [x for x in files if x.startswith(f.name() + ".")]
                + (["jamctl_model.c", "jamctl_model.h"] if "c" in formats else []),
            }
        )
    manifest["files"] = sorted(files + ["manifest.json"])
    return manifest


def sample_points(choice: Choice, cells: int, beta: float, rgs=(1e-6, 0.0, 0.6, 0.99, -0.99)):
    """Input samples for the check: near-isotropic / near-aligned A, rg near 0 and +-1, jammed."""
    n = model.state_size(choice.orientation)
    pts = []
    for rg, A in [
        (rgs[0], np.eye(3) / 3 + 1e-4 * np.diag([1, -1, 0])),
        (rgs[1], np.eye(3) / 3),
        (rgs[2], np.array(model.to_matrix(strain.steady_state(0.6), "planar"))),
        (rgs[3], np.diag([1 - 2e-6, 1e-6, 1e-6])),
        (rgs[4], np.diag([1e-6, 1 - 2e-6, 1e-6])),
    ]:
        a = np.array(model.from_matrix(A, choice.orientation)).ravel()[:n]
        for jammed in (False, True):
            pts.append((rg, A, a, jammed))
    return pts


def _rel(a, b) -> float:
    a, b = np.array(a, float), np.array(b, float)
    return float(np.max(np.abs(a - b) / (1.0 + np.abs(b)))) if a.size else 0.0


def _outs(r) -> list:
    return list(r) if isinstance(r, (list, tuple)) else [r]


def check_export(out: Path, funcs, choice: Choice, cells: int, beta: float, formats) -> dict:
    """Compare loaded / compiled functions with the in-process ones, and Jacobians with central
    finite differences (at the smooth samples)."""
    rng = np.random.default_rng(0)
    report = {
        "max_rel_diff_loaded": None,
        "max_rel_diff_compiled": None,
        "max_rel_diff_fd": 0.0,
        "nonfinite": 0,
        "evaluations": 0,
    }
    lib = out / "jamctl_model.so"
    have_lib = "c" in formats and lib.exists()
    if "casadi" in formats:
        report["max_rel_diff_loaded"] = 0.0
    if have_lib:
        report["max_rel_diff_compiled"] = 0.0
    base = {e["f"].name(): e["f"] for e in funcs}
    for e in funcs:
        f = e["f"]
        samples = _inputs_for(e["jac_of"] or f.name(), choice, cells, beta, rng)
        loaded = ca.Function.load(str(out / f"{f.name()}.casadi")) if "casadi" in formats else None
        ext = ca.external(f.name(), str(lib)) if have_lib else None
        for args in samples:
            ref = _outs(f(*args))
            report["nonfinite"] += sum(int(not np.all(np.isfinite(np.array(r)))) for r in ref)
            if loaded is not None:
                report["max_rel_diff_loaded"] = max(
                    report["max_rel_diff_loaded"],
                    max(_rel(g, r) for g, r in zip(_outs(loaded(*args)), ref)),
                )
            if ext is not None:
                report["max_rel_diff_compiled"] = max(
                    report["max_rel_diff_compiled"],
                    max(_rel(g, r) for g, r in zip(_outs(ext(*args)), ref)),
                )
            report["evaluations"] += 1
            if e["jac_of"] and _smooth(e["jac_of"], args):
                report["max_rel_diff_fd"] = max(
                    report["max_rel_diff_fd"], _fd_check(base[e["jac_of"]], f, e["spec"], args)
                )
    report["passed"] = bool(
        report["nonfinite"] == 0
        and report["max_rel_diff_loaded"] in (None, 0.0)
        and (report["max_rel_diff_compiled"] is None or report["max_rel_diff_compiled"] < 1e-12)
        and report["max_rel_diff_fd"] < 1e-6
    )
    return report


def _fd_check(base: ca.Function, jac: ca.Function, spec, args) -> float:
    """Largest difference of exact Jacobian blocks from central differences, relative."""
    J = _outs(jac(*args))
    names = [jac.name_out(j) for j in range(jac.n_out())]
    worst = 0.0
    for jname, o, i in spec:
        Jex = np.array(ca.densify(ca.DM(J[names.index(jname)])))
        x0 = np.array(args[i], float)
        flat = x0.ravel(order="F")
        cols = []
        for c in range(flat.size):
            # the step never crosses zero (|rg| has a kink there)
            h = 1e-6 * (1 + abs(flat[c]))
            if flat[c] != 0:
                h = min(h, 0.5 * abs(flat[c]))
            ap, am = list(args), list(args)
            xp, xm = flat.copy(), flat.copy()
            xp[c] += h
            xm[c] -= h
            ap[i], am[i] = xp.reshape(x0.shape, order="F"), xm.reshape(x0.shape, order="F")
            fp = np.array(_outs(base(*ap))[o]).ravel(order="F")
            fm = np.array(_outs(base(*am))[o]).ravel(order="F")
            cols.append((fp - fm) / (2 * h))
        Jfd = np.array(cols).T
        worst = max(worst, float(np.max(np.abs(Jfd - Jex)) / (1 + np.max(np.abs(Jex)))))
    return worst


def _smooth(name: str, args) -> bool:
    """Finite differences only where the function is smooth (flowing, positive rates)."""
    if name in ("A_dot", "stress"):
        return bool(np.any(np.array(args[1]) != 0))
    if name == "dae_residual":
        return bool(np.all(np.array(args[1]).ravel()[1::2] > 1e-3))
    return True


def _inputs_for(name: str, choice: Choice, cells: int, beta: float, rng):
    """Sample argument lists for the exported function ``name`` (or its Jacobian)."""
    out = []
    for rg, A, a, jammed in sample_points(choice, cells, beta):
        Lm = np.zeros((3, 3)) if jammed else rng.normal(size=(3, 3)) * 0.3
        if not jammed:
            Lm -= np.trace(Lm) / 3 * np.eye(3)
        if name == "A_dot":
            out.append([A, Lm, [rg, *SHAPE]])
        elif name == "stress":
            out.append([A, 0.5 * (Lm + Lm.T), 1.3, [rg, 0.38, 0.64, beta, 1e-3, 2500.0, *SHAPE]])
        elif name == "tau_cr":
            out.append([A, 1.0 if rg >= 0 else -1.0, 1000.0, [rg, 0.38, 1.0, *SHAPE]])
        elif name == "dae_residual":
            x = np.tile(a, cells) * (1 + 1e-3 * rng.normal(size=a.size * cells))
            z = np.tile([0.98, 0.0 if jammed else 0.05], cells)
            prm = np.r_[
                np.full(cells, 0.0 if jammed else 1.0),
                np.full(cells, rg),
                [0.38, 45.2, 10.0, 1.0, 1.0],
                SHAPE,
            ]
            out.append([x, z, 0.0, [0.1, 1.0], prm])
        elif name in ("dA_dgamma", "dF_da"):
            ap = np.array(model.from_matrix(A, "planar")).ravel()
            out.append([ap, 1.0, [rg, 0.38, 1.0, *SHAPE]])
    return out


def plot_sparsity(path: Path, funcs, title: str) -> None:
    """PNG of the sparsity of the DAE Jacobian d[ode; alg; quad]/d[x; z]."""
    from jamctl.io import plots

    J = next(e["f"] for e in funcs if e["f"].name() == "dae_jac")
    sx, sz = J.sparsity_out(0), J.sparsity_out(1)
    M = np.hstack([np.array(ca.DM(sx, 1)), np.array(ca.DM(sz, 1))])
    fig, ax = plots.subplots(figsize=(6, 6))
    ax.spy(M, markersize=max(0.5, 60 / max(M.shape)), color="k")
    ax.axvline(sx.size2() - 0.5, color="r", lw=0.6)
    ax.set_title(
        f"{title}\n{M.shape[0]}x{M.shape[1]}, nnz = {int(M.sum())} "
        "(left of red: d/dx, right: d/dz)",
        fontsize=9,
    )
    plots.save(fig, path)


def run_export(
    scene, out: Path, formats=FORMATS, check: bool = False, force_model=None,
    force_orientation=None, force: bool = False, level: str = "O2",
) -> dict:  # fmt: skip
    """``jamctl export``: write the functions, the manifest (with the check report) and the
    sparsity picture into ``out``. The grid has the bound of ``jamctl run`` (``force``);
    ``level``: how the C is compiled (:data:`COMPILE`)."""
    from jamctl.discretise.reduction import choose
    from jamctl.io import bounds

    choice = choose(scene, force_model, force_orientation)
    P = scene.parameters
    cells = 1 if choice.model == "homogeneous" else P["cells"]
    bounds.grid(scene, cells, force)
    funcs = all_functions(choice, cells, P["beta"])
    order = {
        "dae_residual.params": [f"flow_{i}" for i in range(cells)]
        + [f"rg_{i}" for i in range(cells)]
        + ["mu_s", "mu_1", "H_over_d", "alpha", "normal_stress_coupling", *SHAPE_NAMES],
        "dae_residual.tau_b": ["tau_b_abs_over_sigma_n", "s"],
        "dae_residual.x": f"[a_1..a_{cells}], a = "
        + (
            "[A_xx, A_yy, A_xy]"
            if choice.orientation == "planar"
            else "[A_xx, A_yy, A_zz, A_xy, A_xz, A_yz]"
        ),
        "dae_residual.z": "[p_1, u_1, ..., p_N, u_N]; u = (mu - mu_s)/mu_1 = I^beta",
        "stress.params": ["rg", "mu_s", "mu_1", "beta", "d", "rho_s", *SHAPE_NAMES],
        "tau_cr.params": ["rg", "mu_s", "normal_stress_coupling", *SHAPE_NAMES],
        "A_dot.params": ["rg", *SHAPE_NAMES],
        "dA_dgamma.q": ["rg", "mu_s", "normal_stress_coupling", *SHAPE_NAMES],
        "shape": "the Eq. (5) shape vector: lambda = (2/pi) atan(lambda_k rg), psi = psi_c "
        "exp(-psi_k rg^2), eta = eta_c atan(eta_k |rg|); *_w = 1 replaces the factor by *_v "
        "(given directly); rate_scale multiplies the psi term and the diffusion (1: D' = "
        "sqrt(2 D':D'), 1/sqrt(2): sqrt(D':D')); this scene's values: shape_values",
        "shape_values": dict(zip(SHAPE_NAMES, P.shape_vector())),
        "beta (compiled into dae_*)": P["beta"],
    }
    manifest = write_export(out, funcs, formats, scene.name, choice, cells, order, level)
    plot_sparsity(
        out / "dae_jacobian_sparsity.png",
        funcs,
        f"{scene.name}: {choice.model}, {cells} cells, {choice.orientation}",
    )
    manifest["files"] = sorted(manifest["files"] + ["dae_jacobian_sparsity.png"])
    manifest["provenance"] = provenance.block(
        {**provenance.from_parameters(P), "note": "the scene's values; every exported function "
         "takes them as inputs (parameter_order), except beta, compiled into dae_*"},
        {"model": choice.model, "orientation": choice.orientation, "cells": cells,
         "formats": list(formats), "check": bool(check)},
    )  # fmt: skip
    if check:
        manifest["check"] = check_export(out, funcs, choice, cells, P["beta"], formats)
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2, allow_nan=False) + "\n")
    return manifest
