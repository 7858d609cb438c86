"""NMPC on Legendre-spline collocation (RESAFE/COL), generic over the OCP.

Usage::

    from exampc.nmpc import Nmpc, OcpDefinition
    ocp = OcpDefinition(states=..., controls=..., parameters=..., dynamics=f,
                        stage_cost=l, layout=SplineLayout(4.0, 3, 4), bounds={...},
                        scale={...}, path_constraints=cbf, relative=("s",))
    nmpc = Nmpc(ocp, solver="sqp-osqp", control_period=0.05)
    plan = nmpc.solve(x0, p)          # warm-started from the previous plan, shifted
    plan = nmpc.solve(x0, p, guess=c) # or from coefficients (variables, sections, order+1)
    plan.coefs, plan.kpis()           # cost, solve_time (s), sqp_iter, qp_iter, status

`dynamics`, `stage_cost` and `path_constraints` take CasADi expressions
(x, u, p, t) with t the prediction time (s); `terminal_cost` takes (x_T, p).
Solvers (`SOLVERS`): "sqp-osqp", "sqp-osqp-rti", "sqp-qpoases", "sqp-daqp",
"sqp-daqp-rti" (one SQP iteration per step), "ipopt".
`Nmpc(..., bootstrap=True)` solves cold starts with IPOPT (full-step SQP from a
car at rest diverges); `rescue=True` re-solves failed steps with IPOPT;
`real_time=n` takes n SQP iterations per warm-started step (RTI);
`fallback=f` reshapes the shifted plan a failed solve falls back to.
`OcpDefinition(soft_bounds={...}, path_penalty=...)` makes bounds and path
constraints soft (exact L1 penalties on slack variables), so a plan always exists.
A failed solve never raises: the plan is the previous one shifted by one
control period, `plan.fallback` is True and `plan.status` says why.
"""

from exampc.nmpc.controller import ACCEPTED, DEFAULT_WARM_START, Nmpc, Plan
from exampc.nmpc.problem import OcpDefinition, ProblemError
from exampc.nmpc.solvers import SOLVERS, make_solver
from exampc.nmpc.transcription import Transcription

__all__ = [
    "ACCEPTED",
    "DEFAULT_WARM_START",
    "SOLVERS",
    "Nmpc",
    "OcpDefinition",
    "Plan",
    "ProblemError",
    "Transcription",
    "make_solver",
]
