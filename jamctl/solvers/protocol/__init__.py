"""Traction protocol design: optimal control of tau_b(t) that reverses a flow without jamming.

The homogeneous layer DAE (``dae.cell_equations``: Eqs. 2, 6 and sigma_yy = -sigma_n, p and u
algebraic) is transcribed with CasADi Opti and solved by IPOPT, either by direct collocation
(Radau, the DAE residuals imposed at the collocation points) or by direct multiple shooting
(RK4 steps or adaptive CVODES on each control interval, the algebraic variables replaced by their
exact closed form).
The traction is piecewise linear on K intervals (the schedule format of
:mod:`jamctl.io.schedule`), in the fixed direction ``s`` of the protocol.

Problem (levels are |tau_b|/tau_cr^s, time t_hat):

    minimise   J in {work = int tau_b gamma_dot dt, T, max tau_b, int tau_b^2 dt}
               + w_smooth sum_k (level_{k+1} - level_k)^2
    subject to the layer DAE from the start state (steady shear in -s, or a jammed state),
               level_min <= level_k <= level_max, |level_{k+1} - level_k| <= rate_max h,
               |tau_b| >= (1 + m) tau_cr(A)   (jamming margin, Eq. 7),
               gamma(T) >= gamma_goal (the reversal completed), T fixed or free.

Because Eq. (2) is rate independent, the orientation path A(gamma) does not depend on the
protocol: the jamming threshold along it and the fastest possible reversal are known before the
solve (strain space), which makes infeasibility explainable in one line. Every designed schedule
is verified by an independent forward simulation (:class:`jamctl.solvers.simulate.Simulator`, tight
tolerance, margin checked between the control points).

The pipeline of a protocol design, one module each: :mod:`.problem` (the problem and what is
known before a solve), :mod:`.transcription` (collocation or multiple shooting, IPOPT),
:mod:`.verification` (the independent simulation), :mod:`.job` (files).
"""

from jamctl.io.settings import METHODS, OBJECTIVES, ProtocolSettings
from jamctl.solvers.protocol.job import run_protocol
from jamctl.solvers.protocol.problem import (
    DEFAULTS,
    Infeasible,
    Problem,
    _cell,
    baselines,
    check_feasible,
    path_facts,
    problem_from_scene,
)
from jamctl.solvers.protocol.transcription import _shooting_integrator, solve
from jamctl.solvers.protocol.verification import verify

__all__ = [
    "ProtocolSettings",
    "DEFAULTS",
    "METHODS",
    "OBJECTIVES",
    "Infeasible",
    "Problem",
    "_cell",
    "_shooting_integrator",
    "baselines",
    "check_feasible",
    "path_facts",
    "problem_from_scene",
    "run_protocol",
    "solve",
    "verify",
]
