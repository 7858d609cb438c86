"""The NMPC: one OCP definition, one solver, warm starts, and a plan that never fails to come."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from threadpoolctl import ThreadpoolController

from exampc.logformat import SolveStatus
from exampc.nmpc.problem import OcpDefinition
from exampc.nmpc.solvers import ACCEPTED, make_solver
from exampc.nmpc.transcription import RegionBounds, Transcription
from exampc.spline import decode

CARRY_VIOLATION = 1.0  # scaled units: a failed budgeted iterate closer than this is kept
SLACK_ACTIVE = 1e-4  # scaled units: a slack above this breaks its soft constraint
RESTART = 5  # solves in a row that fell back before one also tries a cold start
PATIENCE = 12  # budgeted solves in a row that may fall back before one runs over the budget
# Scaled units: an accepted solve whose largest slack is this much over the last plan's is
# checked by the next solver of the chain (the rescue), and the cheaper of the two kept.
SLACK_JUMP = 1.0
WARM_STARTS = ("shift", "cold")
# How far the start the next solve takes by default (the last plan moved on, or the state
# held) is from this step's problem, known before the solve: its cost; its largest and
# summed violations (scaled units) of the equalities (the initial state, continuity and
# dynamics) and of the inequalities; the largest and summed entries of its Lagrangian's
# gradient with the multipliers the solve starts from (the last solve's; 0 after a reset),
# 0 at a solution; and those multipliers' sum. Features of the step
# (`Nmpc.start_residuals`): the solve's effort follows them (the paper-size AVP campaign's
# KPI monitor: cost skill 0.84 -> 0.99, log iterations 0.82 -> 0.88 from the first five;
# the last three, racing monitors of 24 laps: log iterations 0.585 -> 0.617, AUC 0.874 ->
# 0.887; see the README's "The start's residuals" and "The start's Lagrangian").
START_FEATURES = (
    "input_start_cost",
    "input_start_defect_max",
    "input_start_defect_l1",
    "input_start_excess_max",
    "input_start_excess_l1",
    "input_start_stationarity_max",
    "input_start_stationarity_l1",
    "input_start_multiplier_l1",
)
DEFAULT_WARM_START = "shift"  # the previous plan moved on by one control period


@dataclass(frozen=True)
class Plan:
    """One NMPC solve: the open-loop plan and its KPIs.

    coefs: (variables, sections, order + 1) Legendre-spline coefficients (unscaled).
    status: the solver's outcome; when it is not accepted, coefs is the previous
    plan shifted by one control period (fallback = True), then passed through
    the NMPC's fallback rule, if it has one.
    cost: objective of the solver's final iterate. solve_time: wall time (s) of the
    whole control step the NMPC owns (bounds built, start shifted, every attempt,
    fallback); solve_cpu: the thread's CPU time (s) of the same, which machine load
    does not inflate as it does the wall time.
    rescued: the first attempt failed and a later one's plan is used (the full SQP
    after a real-time iteration, or the IPOPT rescue).
    slack: largest slack of the final iterate (scaled units: of the variable over its
    scale, of the path constraint), 0 without soft constraints, nan when no attempt
    returned; above SLACK_ACTIVE a soft constraint is broken in the plan.
    """

    coefs: np.ndarray
    status: SolveStatus
    cost: float
    solve_time: float
    sqp_iter: int
    qp_iter: int
    fallback: bool
    rescued: bool = False
    solve_cpu: float = np.nan
    slack: float = 0.0

    def kpis(self) -> dict[str, float]:
        """KPI columns (without the kpi_ prefix)."""
        return {
            "cost": self.cost,
            "solve_time": self.solve_time,
            "solve_cpu": self.solve_cpu,
            "slack": self.slack,
            "sqp_iter": self.sqp_iter,
            "qp_iter": self.qp_iter,
            "status": int(self.status),
        }


class Nmpc:
    """NMPC on Legendre-spline collocation.

    ocp: the problem. solver: a name of `exampc.nmpc.solvers.SOLVERS`.
    control_period: s between solves (the shift of the warm start).
    warm_start: "shift" (previous plan moved on by one period) or "cold"
    (states held at the estimate, controls zero) when no guess is handed in.
    bootstrap: solve cold starts (no previous plan and no guess, e.g. the first
    step of a run) with IPOPT: full-step SQP from a car held at rest diverges,
    IPOPT's globalization does not (measured on the AVP problem). After RESTART
    solves in a row fell back, an unbudgeted solve also tries it last from the
    estimate held (cold): the shifted fallback plans drift away from the car, and
    a converged racing lap stopped after 2 s of solves failing from them.
    rescue: when the solver fails, solve again with IPOPT from the same start
    before falling back to the shifted plan (`Plan.rescued` says it happened;
    the KPIs then cover both attempts).
    real_time: warm-started solves take this many SQP iterations, 0 converges
    them (real-time iteration, RTI: the shifted plan is close to the new
    solution, so a Newton step or two from it track the solution as the state
    moves); cold starts converge, and so does the SQP when the iterations fail,
    before any rescue. An SQP solver only.
    budget: time (s) a warm-started solve may take, as on a real-time target: the
    SQP starts no iteration it cannot finish within it (`Sqp.within`) and a
    solve it leaves off the constraints falls back at once, with neither the
    converging SQP nor the rescue after it (they would not fit), unless the
    PATIENCE solves before it fell back too: then the full chain runs, over
    the budget, rather than let the plan drift further from the car. After a
    fallback the next solve starts from the last iterate and its multipliers
    when it is off the constraints by less than CARRY_VIOLATION (the plan
    handed out is still the fallback): the SQP goes on converging over the
    steps, where from the fallback plan with its multipliers reset it was seen
    to diverge. Cold starts are not budgeted. IPOPT takes it as its wall-time
    limit (an interrupted interior point is a failed solve). budget_clock: "wall"
    (a real-time target with a core of its own) or "cpu" (the solving thread's CPU
    time, which the load of a shared machine does not inflate), `solvers.CLOCKS`.
    fallback: coefficients -> coefficients, applied to the shifted previous plan
    after a failed solve (for example: lift the throttle), and to an accepted plan the
    SQP restored onto the dynamics after it stopped (`SolverResult.restored`: controls
    it had not finished with); None keeps them as they are.
    codegen: the SQP evaluates its NLP functions as compiled C (`exampc.nmpc.codegen`:
    built with gcc on the first start of a problem, about 12 s for the AVP or racing
    problem, then loaded from the disk cache; 5-8x faster to evaluate than interpreted);
    None: unless the environment has EXAMPC_CODEGEN=0. IPOPT stays interpreted.
    solver_options: settings of the solver, by field name (for the SQP `max_iter`,
    `convexify`, `tol_cost`, ...: see `exampc.nmpc.solvers.Sqp`); the budgeted and
    real-time solvers built from it share them. A name the solver lacks is a ValueError.
    """

    def __init__(
        self,
        ocp: OcpDefinition,
        solver: str = "sqp-osqp",
        control_period: float = 0.05,
        warm_start: str = DEFAULT_WARM_START,
        bootstrap: bool = False,
        rescue: bool = False,
        real_time: int = 0,
        budget: float | None = None,
        fallback: Callable[[np.ndarray], np.ndarray] | None = None,
        codegen: bool | None = None,
        budget_clock: str = "wall",
        solver_options: dict | None = None,
    ):
        if warm_start not in WARM_STARTS:
            raise ValueError(f"warm_start must be one of {WARM_STARTS}, got {warm_start!r}")
        if not 0 < control_period < ocp.layout.horizon:
            raise ValueError(f"control period must be in (0, horizon) s, got {control_period}")
        self.ocp = ocp
        self.solver_name = solver
        self.control_period = float(control_period)
        self.warm_start = warm_start
        self.fallback = fallback
        self.transcription = Transcription(ocp)
        self.solver = make_solver(solver)
        if codegen is None:
            codegen = os.environ.get("EXAMPC_CODEGEN", "1") != "0"
        if codegen and hasattr(self.solver, "codegen"):
            self.solver.codegen = True
        for name, value in (solver_options or {}).items():
            if name not in getattr(self.solver, "__dataclass_fields__", {}):
                raise ValueError(f"solver {solver!r} has no setting {name!r}")
            setattr(self.solver, name, value)
        self.solver.prepare(self.transcription)
        if real_time and not hasattr(self.solver, "real_time"):
            raise ValueError(f"real-time iteration needs an SQP solver, got {solver!r}")
        self._warm = self.solver.real_time(int(real_time)) if real_time else self.solver
        if budget is not None:
            self._warm = self._warm.within(budget, budget_clock)
        self.budget = budget
        self._ipopt = make_solver("ipopt") if (bootstrap or rescue) else None
        if self._ipopt is not None:
            self._ipopt.prepare(self.transcription)
        self._bootstrap = self._ipopt if bootstrap else None
        self._rescue = self._ipopt if rescue else None
        self._shift = self.transcription.shift_operator(self.control_period)
        # the SQP's own (compiled) evaluation; IPOPT's NMPC an interpreted one
        lagrangian = getattr(self.solver, "lagrangian", None)
        self._lagrangian = lagrangian or _interpreted(self.transcription.lagrangian_function())
        self._relative = [ocp.states.index(n) for n in ocp.relative]
        # After the solvers are built: the math libraries they load are then in the process.
        self._threads = OneThread()
        self.reset()

    @property
    def layout(self):
        return self.ocp.layout

    @property
    def variables(self) -> tuple[str, ...]:
        return self.ocp.variables

    def reset(self) -> None:
        """Forget the previous plan and multipliers (a new run)."""
        self._last: np.ndarray | None = None
        self._lam = np.zeros(self.transcription.ng)
        self._failed = 0  # solves in a row that fell back
        self._slack = 0.0  # largest slack of the last accepted plan
        self.solver.reset()

    def shifted(self, coefs: np.ndarray) -> np.ndarray:
        """A plan moved on by one control period, relative states re-zeroed."""
        tr = self.transcription
        moved = (coefs.reshape(tr.nv, -1) @ self._shift.T).reshape(coefs.shape)
        return tr.rezero(moved)

    @property
    def previous(self) -> np.ndarray | None:
        """The coefficients (variables, sections, order + 1) the next solve starts from,
        shifted: the last plan, or a budgeted solve's unfinished iterate; None after reset."""
        return self._last

    def start_residuals(self, x0, params, bounds: RegionBounds | None = None) -> np.ndarray:
        """(len(START_FEATURES),) values of the default start of the next solve from x0 and
        params: the last plan shifted (or a budgeted solve's iterate), the state held
        after a reset or with warm_start "cold". A guess the solve is then handed does not
        enter them: an approximate NMPC that takes them as features predicts the guess
        from them."""
        tr = self.transcription
        x0 = self._estimate(x0)
        start, lam, _ = self._default_start(x0)
        par = np.concatenate([x0, self._parameters(params)])
        lbg, ubg = tr.constraint_bounds(x0, bounds)
        cost, g, gradient = self._lagrangian(tr.from_coefs(start), par, lam)
        excess = np.maximum(np.maximum(lbg - g, g - ubg), 0.0)
        eq, ineq = excess[: tr.rows.dynamics.stop], excess[tr.rows.dynamics.stop :]
        stationarity = np.abs(gradient)
        values = [cost, eq.max(initial=0.0), eq.sum(), ineq.max(initial=0.0), ineq.sum(),
                  stationarity.max(initial=0.0), stationarity.sum(), np.abs(lam).sum()]  # fmt: skip
        return np.array(values, dtype=float)

    def _estimate(self, x0) -> np.ndarray:
        """x0 as the solve takes it: a copy, its relative states at 0."""
        x0 = np.array(x0, dtype=float)
        x0[self._relative] = 0.0
        return x0

    def _parameters(self, params) -> np.ndarray:
        """params as an array, refused by name when it is not the OCP's parameter vector."""
        params = np.asarray(params, dtype=float)
        if params.shape != (self.transcription.np,):
            raise ValueError(f"expected {self.transcription.np} parameters "
                             f"{self.ocp.parameters}, got {params.shape}")  # fmt: skip
        return params

    def _default_start(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """The coefficients and multipliers a solve without a guess starts from, and whether
        they are the last plan shifted with its multipliers (else the state held, without
        multipliers: warm_start "cold", or after a reset)."""
        if self.warm_start == "shift" and self._last is not None:
            return self.shifted(self._last), self._lam, True
        return self.transcription.hold(x0), np.zeros(self.transcription.ng), False

    def solve(
        self, x0, params, guess: np.ndarray | None = None, bounds: RegionBounds | None = None
    ) -> Plan:
        """Solve from the state estimate x0 with parameters params.

        guess: coefficients (variables, sections, order + 1) to start from, e.g. an
        approximate NMPC's prediction; otherwise the warm_start rule applies.
        bounds: region-by-region bounds for this solve (`Transcription.constraint_bounds`).
        Relative states' entries of x0 are ignored (they start at 0).
        """
        tic, cpu = time.perf_counter(), time.thread_time()
        with self._threads:  # small matrices: threads only fight
            plan = self._solve(x0, params, guess, bounds)
        return replace(
            plan, solve_time=time.perf_counter() - tic, solve_cpu=time.thread_time() - cpu
        )

    def _solve(self, x0, params, guess, bounds) -> Plan:
        """`solve` without its clock and thread limit; the plan's times are left 0."""
        tr = self.transcription
        x0 = self._estimate(x0)
        params = self._parameters(params)
        solver = self._warm
        if guess is not None:
            start = guess
        else:
            start, self._lam, shifted = self._default_start(x0)
            if not shifted:
                solver = self._bootstrap or self.solver
        lbg, ubg = tr.constraint_bounds(x0, bounds)
        par = np.concatenate([x0, params])
        chain = [solver]
        budgeted = self.budget is not None and solver is self._warm and self._failed < PATIENCE
        if solver is not self.solver and solver is self._warm and not budgeted:
            chain.append(self.solver)  # a real-time iteration that fails: converge the SQP
        if self._rescue is not None and all(self._rescue is not a for a in chain) and not budgeted:
            chain.append(self._rescue)
        starts = [(tr.from_coefs(start), self._lam)] * len(chain)
        cold = self._bootstrap
        if self._failed >= RESTART and not budgeted and cold is not None and cold is not solver:
            # The shifted plans have drifted from the car: start over from it, cold.
            chain.append(cold)
            starts.append((tr.from_coefs(tr.hold(x0)), np.zeros(tr.ng)))
        res, rescued, spent, suspect = None, False, np.zeros(2, int), None
        for k, (attempt, (z0, lam0)) in enumerate(zip(chain, starts, strict=True)):
            res = _attempt(attempt, z0, lam0, par, lbg, ubg)
            if res is not None:
                spent += (res.sqp_iter, res.qp_iter)
                res = replace(res, sqp_iter=int(spent[0]), qp_iter=int(spent[1]))
                if res.status in ACCEPTED:
                    # The SQP can converge to a point of its penalty far off the soft
                    # constraints (built-in track 1: slack 10, cost 559, where IPOPT finds
                    # -0.59 without slack, one step in every three or four); such a jump
                    # from the last plan's slack goes on to the rescue.
                    if k + 1 < len(chain) and _slack(tr, res) > self._slack + SLACK_JUMP:
                        suspect = res
                        continue
                    rescued = k > 0
                    break
        if suspect is not None:
            if res is None or res.status not in ACCEPTED or res.cost >= suspect.cost:
                res = replace(suspect, sqp_iter=int(spent[0]), qp_iter=int(spent[1]))
            else:
                rescued = True
        if res is not None and res.status in ACCEPTED:
            coefs, fallback = tr.to_coefs(res.z), False
            if res.restored and self.fallback is not None:
                coefs = self.fallback(coefs)  # the stopped SQP's controls: as cautious
            self._lam = res.lam
        else:
            prior = self._last if self._last is not None else tr.hold(x0)
            coefs, fallback = self.shifted(prior) if self._last is not None else prior, True
            if self.fallback is not None:
                coefs = self.fallback(coefs)
            self._lam = np.zeros(tr.ng)
        self._last = coefs
        self._failed = self._failed + 1 if fallback else 0
        if fallback and self.budget is not None and res is not None:
            if np.all(np.isfinite(res.z)) and res.violation < CARRY_VIOLATION:
                self._last, self._lam = tr.to_coefs(res.z), res.lam
        if res is None:
            return Plan(coefs, SolveStatus.FAILED, np.nan, 0.0, 0, 0, True, slack=np.nan)
        slack = _slack(tr, res)
        if not fallback:
            self._slack = slack
        return Plan(
            coefs, res.status, res.cost, 0.0, res.sqp_iter, res.qp_iter, fallback, rescued,
            slack=slack,
        )  # fmt: skip

    def trajectory(self, plan: Plan, name: str, t) -> np.ndarray:
        """Samples of one planned variable at prediction times t (s)."""
        return decode(self.layout, plan.coefs[self.variables.index(name)], np.asarray(t))


class OneThread:
    """A context that limits the math libraries loaded when it was made (threadpoolctl's
    controllers: OpenBLAS of numpy and scipy) to one thread, and gives back what they had.
    Their counts are read and set directly: threadpoolctl's `limit` context took 40 us a
    solve (1 % of an AVP step), this 3-12 us."""

    def __init__(self):
        self._libraries = ThreadpoolController().lib_controllers
        self._changed: list = []

    def __enter__(self) -> OneThread:
        self._changed = []
        for library in self._libraries:
            count = library.get_num_threads()
            if count != 1:
                library.set_num_threads(1)
                self._changed.append((library, count))
        return self

    def __exit__(self, *exc) -> None:
        for library, count in self._changed:
            library.set_num_threads(count)


def _interpreted(function) -> Callable[..., tuple]:
    """(z, P, lam) -> (objective, g, gradient) of `Transcription.lagrangian_function`, as
    it is."""

    def evaluate(*args: np.ndarray) -> tuple:
        f, *arrays = function(*args)
        return float(f), *(np.asarray(a).ravel() for a in arrays)

    return evaluate


def _slack(tr: Transcription, res) -> float:
    """The largest slack of a solve's result (scaled units; 0 without soft constraints)."""
    return float(np.max(res.z[tr.ncoef :], initial=0.0))


def _attempt(solver, z, lam, par, lbg, ubg):
    """One solve; a numerical breakdown inside the solver counts as a failed solve (None)."""
    try:
        return solver.solve(z, lam, par, lbg, ubg)
    except (RuntimeError, FloatingPointError, np.linalg.LinAlgError):
        return None
