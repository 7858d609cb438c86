"""The NMPC machinery on a problem small enough to know its answer: a double integrator
with a speed limit below its reference. Every solver agrees; the plan starts at the
estimate, obeys the dynamics at the collocation points and its bounds on dense samples
(the hull guarantee); warm starts help; a failed solve never raises."""

from __future__ import annotations

import dataclasses
import itertools

import casadi as ca
import numpy as np
import pytest
from numpy.polynomial import legendre as npleg

from exampc.hull import dense_violation
from exampc.logformat import SolveStatus
from exampc.nmpc import ACCEPTED, SOLVERS, Nmpc, OcpDefinition, ProblemError, Transcription, solvers
from exampc.nmpc.controller import PATIENCE, RESTART, START_FEATURES
from exampc.scenarios import avp, racing
from exampc.spline import SplineLayout, decode, fit

LAYOUT = SplineLayout(horizon=2.0, sections=3, order=4, regions=2)
V_MAX = 0.8  # m/s, below the reference of 1 m/s: the bound is active


def double_integrator(path_constraints=None, **kw) -> OcpDefinition:
    return OcpDefinition(
        states=("p", "v"),
        controls=("a",),
        parameters=("v_ref",),
        dynamics=lambda x, u, p, t: ca.vertcat(x[1], u[0]),
        stage_cost=lambda x, u, p, t: (x[1] - p[0]) ** 2 + 0.1 * u[0] ** 2,
        layout=LAYOUT,
        bounds={"v": (-V_MAX, V_MAX), "a": (-1.0, 1.0)},
        path_constraints=path_constraints,
        **kw,
    )


@pytest.fixture(scope="module")
def plans():
    ocp = double_integrator()
    out = {}
    for name in SOLVERS:
        nmpc = Nmpc(ocp, solver=name, control_period=0.1)
        out[name] = (nmpc, nmpc.solve([0.0, 0.0], [1.0]))
    return out


def test_every_solver_converges_to_the_same_plan(plans):
    costs = {name: plan.cost for name, (_, plan) in plans.items()}
    assert all(plan.status == SolveStatus.SOLVED for _, plan in plans.values()), costs
    ref = plans["ipopt"][1]
    for name, (_, plan) in plans.items():
        assert plan.cost == pytest.approx(ref.cost, rel=1e-4), name
        np.testing.assert_allclose(plan.coefs, ref.coefs, atol=2e-3, err_msg=name)
        # One thread's CPU time is no more than the wall time (up to the clocks' resolution).
        assert 0 < plan.solve_cpu <= plan.solve_time + 1e-4 and plan.sqp_iter >= 1
        kpis = {"cost", "solve_time", "solve_cpu", "slack", "sqp_iter", "qp_iter", "status"}
        assert set(plan.kpis()) == kpis and plan.slack == 0.0  # no soft constraints


def test_the_plan_starts_at_the_estimate_and_obeys_the_dynamics(plans):
    _, plan = plans["sqp-osqp"]
    p, v, a = plan.coefs
    assert decode(LAYOUT, p, np.array([0.0]))[0] == pytest.approx(0.0, abs=1e-8)
    tau, _ = npleg.leggauss(LAYOUT.order)
    edges = LAYOUT.section_times
    t = np.concatenate([lo + (tau + 1) / 2 * (hi - lo) for lo, hi in itertools.pairwise(edges)])
    np.testing.assert_allclose(decode(LAYOUT, p, t, derivative=1), decode(LAYOUT, v, t), atol=1e-6)
    np.testing.assert_allclose(decode(LAYOUT, v, t, derivative=1), decode(LAYOUT, a, t), atol=1e-6)
    # Sections join: value at each inner break from both sides.
    for b in edges[1:-1]:
        left, right = decode(LAYOUT, v, np.array([b - 1e-9, b + 1e-9]))
        assert left == pytest.approx(right, abs=1e-6)


def test_the_plan_keeps_its_bounds_on_dense_samples(plans):
    for name, (nmpc, plan) in plans.items():
        lower = [nmpc.ocp.bounds.get(v, (-np.inf, np.inf))[0] for v in nmpc.variables]
        upper = [nmpc.ocp.bounds.get(v, (-np.inf, np.inf))[1] for v in nmpc.variables]
        check = dense_violation(LAYOUT, plan.coefs, lower, upper, samples_per_section=500)
        assert check.magnitude.max() < 1e-5, (name, check.magnitude)
        # The speed limit is active: the plan rides it.
        v = decode(LAYOUT, plan.coefs[1], np.linspace(1.0, 2.0, 50))
        assert v.max() > V_MAX - 1e-3


def test_a_shifted_warm_start_converges_in_few_iterations():
    nmpc = Nmpc(double_integrator(), solver="sqp-qpoases", control_period=0.1)
    first = nmpc.solve([0.0, 0.0], [1.0])
    moved = decode(LAYOUT, first.coefs[:2], np.array([0.1]))[:, 0]
    again = nmpc.solve(moved, [1.0])
    assert again.status == SolveStatus.SOLVED and again.sqp_iter <= 3
    assert again.cost < first.cost  # the car is further along and faster


def test_the_start_residuals_measure_the_default_start_against_the_step_s_problem():
    """START_FEATURES: the held state's cost after a reset; after a solve, the plan moved on
    against the next step; a state off the plan's prediction shows in the initial rows'
    defect alone; the Lagrangian's gradient with the last solve's multipliers (none after a
    reset: the cost's alone); the interpreted functions (IPOPT's NMPC) give what the
    compiled SQP's do; warm_start "cold" starts from the held state whatever was solved."""
    residuals = {}
    for solver in ("sqp-daqp", "ipopt"):
        nmpc = Nmpc(double_integrator(), solver=solver, control_period=0.1)
        cold = nmpc.start_residuals([0.0, 0.0], [1.0])
        # held at rest: (v - v_ref)^2 = 1 over the 2 s horizon, the start on every constraint;
        # the cost's gradient in v's offsets is -2 x each section's length (3 x 2/3 s), in its
        # higher coefficients 0 (Legendre's are orthogonal to a constant); no multipliers yet
        np.testing.assert_allclose(cold, [2.0, 0.0, 0.0, 0.0, 0.0, 4 / 3, 4.0, 0.0], atol=1e-12)
        first = nmpc.solve([0.0, 0.0], [1.0])
        moved = decode(LAYOUT, first.coefs[:2], np.array([0.1]))[:, 0]
        on_plan = nmpc.start_residuals(moved, [1.0])
        off_plan = nmpc.start_residuals(moved + np.array([0.0, 0.05]), [1.0])
        assert len(on_plan) == len(START_FEATURES) and np.isfinite(on_plan).all()
        assert 0 < on_plan[0] < first.cost  # the car is further along and faster
        assert on_plan[7] > 0  # the first solve's multipliers: its start is on a bound
        # 0.05 m/s off (scale 1): the initial row of v, one row, and nothing else moves (x0
        # enters the constraints' bounds alone, not their gradients)
        np.testing.assert_allclose(off_plan - on_plan, [0, 0, 0.05, 0, 0, 0, 0, 0], atol=1e-9)
        residuals[solver] = on_plan
    np.testing.assert_allclose(residuals["ipopt"], residuals["sqp-daqp"], atol=2e-3, rtol=1e-3)
    cold_nmpc = Nmpc(double_integrator(), solver="sqp-daqp", control_period=0.1, warm_start="cold")
    cold_nmpc.solve([0.0, 0.0], [1.0])  # its next solve starts from the held state again
    np.testing.assert_allclose(cold_nmpc.start_residuals([0.0, 0.0], [1.0]), cold, atol=1e-12)
    nmpc.reset()
    np.testing.assert_allclose(nmpc.start_residuals([0.0, 0.0], [1.0]), cold, atol=1e-12)


@pytest.mark.parametrize("solver", ["sqp-daqp", "ipopt"])
def test_the_lagrangian_gradient_vanishes_at_a_solution_with_its_multipliers(solver):
    """The sign and the multipliers of the stationarity feature: grad f + J' lam is 0 at a
    converged solve's point with its multipliers, and not with them left out."""
    nmpc = Nmpc(double_integrator(), solver=solver, control_period=0.1)
    tr, x0 = nmpc.transcription, np.zeros(2)
    par = np.concatenate([x0, [1.0]])
    res = nmpc.solver.solve(tr.from_coefs(tr.hold(x0)), np.zeros(tr.ng), par,
                            *tr.constraint_bounds(x0))  # fmt: skip
    assert res.status == SolveStatus.SOLVED
    cost, _, gradient = nmpc._lagrangian(res.z, par, res.lam)
    assert cost == pytest.approx(res.cost, abs=1e-9)
    assert np.abs(gradient).max() < 1e-6
    assert np.abs(nmpc._lagrangian(res.z, par, 0 * res.lam)[2]).max() > 0.5


def test_a_parameter_vector_of_the_wrong_size_is_refused_by_name():
    """The solve and the start's residuals (which the closed loop asks for first) alike."""
    nmpc = Nmpc(double_integrator(), solver="sqp-daqp", control_period=0.1)
    for call in (nmpc.start_residuals, nmpc.solve):
        with pytest.raises(ValueError, match=r"expected 1 parameters \('v_ref',\), got \(2,\)"):
            call([0.0, 0.0], [1.0, 2.0])


def test_a_guess_is_used_and_checked():
    nmpc = Nmpc(double_integrator(), solver="sqp-daqp", control_period=0.1, warm_start="cold")
    plan = nmpc.solve([0.0, 0.2], [1.0])
    nmpc.reset()
    again = nmpc.solve([0.0, 0.2], [1.0], guess=plan.coefs)
    assert again.sqp_iter <= 2
    np.testing.assert_allclose(again.coefs, plan.coefs, atol=1e-6)
    with pytest.raises(ValueError, match="shape"):
        nmpc.solve([0.0, 0.2], [1.0], guess=plan.coefs[:, :2])
    with pytest.raises(ValueError, match="parameters"):
        nmpc.solve([0.0, 0.2], [1.0, 2.0])


def test_an_infeasible_problem_is_a_status_and_the_previous_plan_shifted():
    # Ask for p >= 10 m within 2 s at <= 0.8 m/s: impossible.
    def too_far(x, u, p, t):
        return ca.vertcat(x[0] - 10.0 * t / 2.0)

    for name in SOLVERS:
        nmpc = Nmpc(double_integrator(path_constraints=too_far), solver=name, control_period=0.1)
        plan = nmpc.solve([0.0, 0.0], [1.0])
        assert plan.status not in ACCEPTED and plan.fallback, name
        assert np.all(np.isfinite(plan.coefs))
        second = nmpc.solve([0.0, 0.0], [1.0])
        assert second.fallback
        np.testing.assert_allclose(second.coefs, nmpc.shifted(plan.coefs), atol=1e-12)


def test_relative_states_start_at_zero():
    nmpc = Nmpc(double_integrator(relative=("p",)), solver="sqp-daqp", control_period=0.1)
    plan = nmpc.solve([123.0, 0.0], [1.0])
    assert decode(LAYOUT, plan.coefs[0], np.array([0.0]))[0] == pytest.approx(0.0, abs=1e-8)


def test_the_shift_moves_a_trajectory_by_one_period():
    tr = Transcription(double_integrator())
    t = np.linspace(0, LAYOUT.horizon, 200)
    coefs = fit(LAYOUT, t, np.sin(t)).coefs
    moved = (coefs.reshape(1, -1) @ tr.shift_operator(0.1).T).reshape(coefs.shape)
    whole = np.linspace(0.0, LAYOUT.horizon, 50)  # the last section carried on past T
    np.testing.assert_allclose(decode(LAYOUT, moved, whole), np.sin(whole + 0.1), atol=3e-3)


def test_a_definition_that_does_not_fit_is_refused():
    with pytest.raises(ProblemError, match="unknown"):
        double_integrator(scale={"nope": 1.0})
    with pytest.raises(ProblemError, match="relative"):
        double_integrator(relative=("a",))
    with pytest.raises(ValueError, match="unknown solver"):
        Nmpc(double_integrator(), solver="simplex")


def test_soft_constraints_keep_a_plan_where_hard_ones_have_none():
    # From 0.8 m/s, v <= 0.5 - 0.1 t (a path constraint) is broken at once: no plan exists
    # with it hard. Soft (an L1 penalty), the plan slows down and keeps it once it can.
    def slower(x, u, p, t):
        return ca.vertcat(0.5 - 0.1 * t - x[1])

    hard = Nmpc(double_integrator(path_constraints=slower), solver="sqp-daqp")
    assert hard.solve([0.0, 0.8], [1.0]).fallback
    for name in ("sqp-daqp", "ipopt"):
        ocp = double_integrator(path_constraints=slower, path_penalty=10.0, soft_bounds={"v": 10.0})
        nmpc = Nmpc(ocp, solver=name)
        plan = nmpc.solve([0.0, 0.8], [1.0])
        assert plan.status == SolveStatus.SOLVED and not plan.fallback, name
        # It can hold from t = 0.33 s on (at 1 m/s^2): so it does on the later sections,
        # where it is enforced (collocation points and section ends).
        tau = np.append(npleg.leggauss(LAYOUT.order)[0], 1.0)
        edges = LAYOUT.section_times
        t = np.concatenate(
            [lo + (tau + 1) / 2 * (hi - lo) for lo, hi in itertools.pairwise(edges[1:])]
        )
        v = decode(LAYOUT, plan.coefs[1], t)
        assert np.all(v <= 0.5 - 0.1 * t + 1e-4), name
        assert np.any(v > 0.5 - 0.1 * t - 1e-3), name  # and it is active there
    # Where a soft variable's bound holds, the soft plan is the hard one.
    soft = Nmpc(double_integrator(soft_bounds={"v": 10.0}), solver="sqp-daqp")
    hard = Nmpc(double_integrator(), solver="sqp-daqp")
    plans = [nmpc.solve([0.0, 0.0], [1.0]) for nmpc in (soft, hard)]
    np.testing.assert_allclose(plans[0].coefs, plans[1].coefs, atol=1e-4)
    with pytest.raises(ProblemError, match="soft_bounds"):
        double_integrator(soft_bounds={"p": 1.0})


def test_a_state_past_its_soft_bound_is_let_off_in_the_first_region_alone():
    """From v = 1.2, past its bound of 0.8: a soft bound holds v0 in the first hull region
    alone, and the plan comes back under the bound after it (its slack's penalty), where
    one widened over the whole horizon would keep v at the reference (1 m/s) all along,
    without penalty (a racing car past its width bound kept that w into a narrow stretch
    and left the track). A hard bound is widened over the horizon: a plan exists."""
    x0 = np.array([0.0, 1.2])
    soft = Nmpc(double_integrator(soft_bounds={"v": 10.0}), solver="sqp-daqp")
    tr = soft.transcription
    _, ubg = tr.constraint_bounds(x0)
    upper = tr._hull_side == 1  # the soft bound's upper rows (points - slack <= hi)
    first = tr._hull_region == 0
    hull_ubg = ubg[tr.rows.hull] * tr.scale[1]
    assert np.all(hull_ubg[upper & first] == pytest.approx(1.2))
    assert np.all(hull_ubg[upper & ~first] == pytest.approx(V_MAX))
    plan = soft.solve(x0, [1.0])
    assert plan.status == SolveStatus.SOLVED
    later = np.linspace(LAYOUT.section_times[1], LAYOUT.section_times[-1], 20)
    assert np.all(decode(LAYOUT, plan.coefs[1], later) <= V_MAX + 1e-3)
    hard = Nmpc(double_integrator(), solver="sqp-daqp")
    _, ubg = hard.transcription.constraint_bounds(x0)
    rows = hard.transcription._hull_var == 1
    assert np.all(ubg[hard.transcription.rows.hull][rows] * hard.transcription.scale[1] >= 1.2)
    assert not hard.solve(x0, [1.0]).fallback


def test_real_time_iteration_takes_one_step_from_the_shifted_plan():
    rti = Nmpc(double_integrator(), solver="sqp-daqp", control_period=0.1, real_time=True)
    full = Nmpc(double_integrator(), solver="sqp-daqp", control_period=0.1)
    first = rti.solve([0.0, 0.0], [1.0])
    assert first.status == SolveStatus.SOLVED and first.sqp_iter > 1  # a cold start converges
    full.solve([0.0, 0.0], [1.0])
    moved = decode(LAYOUT, first.coefs[:2], np.array([0.1]))[:, 0]
    step, converged = rti.solve(moved, [1.0]), full.solve(moved, [1.0])
    assert step.sqp_iter == 1 and not step.fallback
    np.testing.assert_allclose(step.coefs, converged.coefs, atol=0.05)
    with pytest.raises(ValueError, match="SQP"):
        Nmpc(double_integrator(), solver="ipopt", real_time=True)


def test_a_time_budget_cuts_the_iterations_and_skips_the_rescue_a_while():
    def too_far(x, u, p, t):  # infeasible, as above
        return ca.vertcat(x[0] - 10.0 * t / 2.0)

    def nmpc(budget, ocp=None, rescue=False):
        return Nmpc(
            ocp or double_integrator(), solver="sqp-daqp", control_period=0.1, budget=budget,
            rescue=rescue,
        )  # fmt: skip

    roomy, tight, free = nmpc(10.0), nmpc(1e-9), nmpc(None)
    for controller in (roomy, tight, free):
        first = controller.solve([0.0, 0.0], [1.0])
        assert first.status == SolveStatus.SOLVED and first.sqp_iter > 1  # cold: not budgeted
    moved = [0.05, 0.3]
    plans = [controller.solve(moved, [1.0]) for controller in (roomy, tight, free)]
    np.testing.assert_allclose(plans[0].coefs, plans[2].coefs, atol=1e-12)
    assert plans[0].sqp_iter == plans[2].sqp_iter > 1
    assert plans[1].sqp_iter == 1 and plans[1].status == SolveStatus.ITERATION_LIMIT
    assert not plans[1].fallback
    # A budgeted solve that fails falls back at once: no converging SQP, no IPOPT rescue.
    budgeted = nmpc(1e-9, double_integrator(path_constraints=too_far), rescue=True)
    rescued = nmpc(None, double_integrator(path_constraints=too_far), rescue=True)
    for controller in (budgeted, rescued):
        controller.solve([0.0, 0.0], [1.0])
    # The cold start fell back too: PATIENCE - 1 budgeted fallbacks follow.
    late = [budgeted.solve([0.0, 0.0], [1.0]) for _ in range(PATIENCE - 1)]
    assert all(p.fallback and p.sqp_iter == 1 and not p.rescued for p in late)
    assert rescued.solve([0.0, 0.0], [1.0]).sqp_iter > 1
    # After PATIENCE fallbacks in a row the full chain runs, over the budget.
    assert budgeted.solve([0.0, 0.0], [1.0]).sqp_iter > 1
    # IPOPT takes the budget as its wall-time limit: an interrupted solve falls back.
    ipopt = Nmpc(double_integrator(), solver="ipopt", control_period=0.1, budget=1e-9)
    assert ipopt.solve([0.0, 0.0], [1.0]).status == SolveStatus.SOLVED  # cold: not budgeted
    assert ipopt.solve(moved, [1.0]).fallback
    with pytest.raises(ValueError, match="positive"):
        nmpc(0.0)


def test_a_failed_budgeted_solve_hands_out_the_fallback_and_keeps_its_iterate(monkeypatch):
    # Any violation fails a budgeted solve here, so one SQP step on the nonlinear v^2 <= 0.3
    # leaves an iterate that is close (under CARRY_VIOLATION) but not accepted.
    monkeypatch.setattr(solvers, "RTI_TOL_FEAS", 0.0)

    def slow(x, u, p, t):
        return ca.vertcat(0.3 - x[1] ** 2)

    nmpc = Nmpc(
        double_integrator(path_constraints=slow), solver="sqp-daqp", control_period=0.1,
        budget=1e-9,
    )  # fmt: skip
    first = nmpc.solve([0.0, 0.0], [1.0])
    assert not first.fallback
    plan = nmpc.solve([0.1, 0.6], [1.0])  # from 0.6 m/s, beyond 0.55: the step is not exact
    assert plan.fallback and plan.sqp_iter == 1
    np.testing.assert_allclose(plan.coefs, nmpc.shifted(first.coefs), atol=1e-12)
    assert not np.allclose(nmpc.previous, plan.coefs, atol=1e-6)  # the iterate, kept


def test_after_restart_fallbacks_in_a_row_a_solve_also_tries_a_cold_start(monkeypatch):
    nmpc = Nmpc(double_integrator(), "sqp-daqp", 0.1, bootstrap=True, rescue=True)
    tr = nmpc.transcription
    assert not nmpc.solve([0.0, 0.0], [1.0]).fallback  # the bootstrap
    cold = tr.from_coefs(tr.hold(np.zeros(2)))
    ipopt = nmpc._ipopt.solve
    starts = []

    def failed(z, lam, *args):
        return solvers.SolverResult(z, lam, SolveStatus.FAILED, 1, 1, np.nan, np.inf)

    def cold_only(z, lam, *args):  # injected: every start but the cold one fails
        starts.append("cold" if np.array_equal(z, cold) else "shifted")
        return ipopt(z, lam, *args) if starts[-1] == "cold" else failed(z, lam)

    monkeypatch.setattr(nmpc.solver, "solve", failed)
    monkeypatch.setattr(nmpc._ipopt, "solve", cold_only)
    plans = [nmpc.solve([0.0, 0.0], [1.0]) for _ in range(RESTART + 1)]
    assert [p.fallback for p in plans] == [True] * RESTART + [False]
    assert starts == ["shifted"] * (RESTART + 1) + ["cold"]  # last, after the rescue
    assert plans[-1].rescued and plans[-1].status == SolveStatus.SOLVED
    assert nmpc.solve([0.0, 0.0], [1.0]).fallback  # counted afresh: no cold start yet
    assert starts[-1] == "shifted"


def test_the_equalities_are_eliminated_section_by_section_as_one_dense_solve_would():
    tr = Transcription(double_integrator())
    fun = solvers.NlpFunctions(tr)
    elim = fun.elimination
    # One block per section: its initial or continuity rows and its collocation rows.
    assert [len(rows) for rows, _ in elim.blocks] == [2 + 4 * 2, 3 + 4 * 2, 3 + 4 * 2]
    rng = np.random.default_rng(0)
    *_, jac, _ = fun.evaluate(rng.normal(size=tr.nz), [0.3, 0.1, 1.0], np.zeros(tr.ng))
    jac_eq = jac[: fun.n_eq].copy()
    dense = jac_eq[:, fun.dependent]
    rhs = rng.normal(size=(fun.n_eq, 3))
    assert elim.factor(jac_eq)
    np.testing.assert_allclose(elim.solve(rhs), np.linalg.solve(dense, rhs), atol=1e-10)
    r = rng.normal(size=fun.n_eq)
    np.testing.assert_allclose(elim.solve_transposed(r), np.linalg.solve(dense.T, r), atol=1e-10)
    # A singular block is reported, not solved.
    jac_eq[:, fun.dependent[0]] = 0.0
    assert not elim.factor(jac_eq)
    # A pattern that does not split by section is one block: a dense LU.
    pattern = np.ones((fun.n_eq, tr.nz), bool)
    section = (np.arange(tr.nz) // tr.m1) % tr.ns
    whole = solvers.Elimination(pattern, fun.dependent, section)
    assert len(whole.blocks) == 1 and whole.factor(jac[: fun.n_eq])
    np.testing.assert_allclose(whole.solve(rhs), np.linalg.solve(dense, rhs), atol=1e-10)


def test_the_sqp_stops_when_its_contracting_steps_leave_an_error_under_the_tolerance():
    tol = 1e-3
    assert solvers._converged(5e-4, 1.0, np.inf, tol)  # a step under the tolerance
    assert not solvers._converged(5e-3, 1.0, np.inf, tol)  # the first step: no rate yet
    # 6e-2 then 5e-3: rate 0.083, error left at most 0.083 / 0.917 * 5e-3 = 4.5e-4.
    assert solvers._converged(5e-3, 1.0, 6e-2, tol)
    assert not solvers._converged(5e-3, 1.0, 8e-3, tol)  # contracting too slowly
    assert not solvers._converged(5e-3, 0.5, 6e-2, tol)  # a damped step says nothing
    assert not solvers._converged(2e-2, 1.0, 6e-2, tol)  # error left 1e-2


def test_on_a_nearly_flat_cost_the_sqp_stops_when_its_step_would_gain_under_tol_cost():
    # Curvature well under the Hessian floor: the floored steps crawl to the optimum, for
    # all 15 iterations; the QP's model says early on that what is left is worth less.
    ocp = dataclasses.replace(
        double_integrator(),
        stage_cost=lambda x, u, p, t: 1e-3 * (x[1] - p[0]) ** 2 + 1e-6 * u[0] ** 2,
    )
    plans = {}
    for tol in (None, 1e-4):
        nmpc = Nmpc(ocp, "sqp-daqp", 0.1, solver_options={"tol_cost": tol})
        plans[tol] = nmpc.solve([0.0, 0.0], [1.0], guess=nmpc.transcription.hold(np.zeros(2)))
        assert plans[tol].status == SolveStatus.SOLVED
    assert plans[None].sqp_iter >= 10 and plans[1e-4].sqp_iter <= 3
    assert abs(plans[1e-4].cost - plans[None].cost) <= 1e-4  # tol_cost x max(1, |cost|)
    assert plans[1e-4].cost > plans[None].cost  # stopped short: the converged plan is better


def test_multipliers_past_the_cap_are_reset_before_they_blow_up_the_hessian():
    # A nonlinear path constraint: its multipliers weigh in the Lagrangian Hessian.
    def path(x, u, p, t):
        return ca.vertcat(0.8 - x[1] ** 2 - 0.5 * x[0] ** 2)

    for cap in (None, 1e7):
        options = {"max_multiplier": cap}
        nmpc = Nmpc(double_integrator(path), "sqp-daqp", 0.1, solver_options=options)
        start = nmpc.transcription.hold(np.zeros(2))
        ref = nmpc.solve([0.0, 0.0], [1.0], guess=start)
        nmpc._lam = np.full(nmpc.transcription.ng, 1e8)  # as a diverged solve leaves them
        plan = nmpc.solve([0.0, 0.0], [1.0], guess=start)
        assert ref.status == plan.status == SolveStatus.SOLVED
        gap = np.max(np.abs(plan.coefs - ref.coefs))
        if cap is None:  # the steps so short that the first is taken for convergence
            assert plan.sqp_iter == 1 and gap > 0.1
        else:
            assert gap < 1e-6 and np.max(np.abs(nmpc._lam)) < cap


def test_the_qp_hot_started_from_the_multipliers_finds_the_same_steps_in_fewer_changes():
    runs = {}
    for hot in (False, True):
        nmpc = Nmpc(double_integrator(), "sqp-daqp", 0.1)
        nmpc.solver.qp.hot_start = hot
        nmpc.solve([0.0, 0.0], [1.0])
        runs[hot] = [nmpc.solve([0.1 * k, 0.4], [1.5]) for k in range(3)]  # v at its bound
    for cold, warm in zip(runs[False], runs[True], strict=True):
        assert cold.status == warm.status == SolveStatus.SOLVED
        np.testing.assert_allclose(warm.coefs, cold.coefs, atol=1e-9)
    assert sum(p.qp_iter for p in runs[True]) < sum(p.qp_iter for p in runs[False])


@pytest.mark.parametrize("task", ["racing", "double integrator"])
def test_the_jacobian_s_equality_and_sparse_inequality_rows_are_casadi_s_of_each_evaluation(task):
    if task == "racing":
        tr, par = Transcription(racing.racing_ocp()), None
    else:
        tr, par = Transcription(double_integrator()), [0.3, 0.1, 1.0]
    fun = solvers.NlpFunctions(tr)
    dense = ca.Function("jacobian", [tr.z, tr.parameters], [ca.jacobian(tr.g, tr.z)])
    rng = np.random.default_rng(1)
    for _ in range(2):  # the second evaluation overwrites what the first gave
        z, lam = rng.normal(size=tr.nz), rng.normal(size=tr.ng)
        p = rng.normal(size=tr.parameters.numel()) if par is None else par
        _, _, _, jac_eq, _ = fun.evaluate(z, p, lam)
        jac = np.array(dense(z, p))
        assert np.count_nonzero(jac[fun.n_eq :]) > 0
        np.testing.assert_allclose(jac_eq, jac[: fun.n_eq], rtol=1e-12, atol=1e-12)
        ineq = fun.inequality_jacobian().toarray()
        np.testing.assert_allclose(ineq, jac[fun.n_eq :], rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(fun.inequality_transposed.toarray(), ineq.T)


@pytest.mark.parametrize("task", ["avp", "racing", "double integrator"])
def test_the_hessian_assembled_from_the_points_is_the_lagrangians(task):
    ocp = {
        "avp": lambda: avp.avp_ocp(),
        "racing": lambda: racing.racing_ocp(),
        "double integrator": lambda: double_integrator(
            path_constraints=lambda x, u, p, t: ca.vertcat(0.3 - x[1] ** 2, x[0] * u[0] + t),
            terminal_cost=lambda x, p: x[0] ** 2 * x[1] * p[0],
            soft_bounds={"v": 10.0},
        ),
    }[task]()
    tr = Transcription(ocp)
    fun = solvers.NlpFunctions(tr)
    lam = ca.SX.sym("lam", tr.ng)
    lagrangian = tr.f + ca.dot(lam, tr.g)
    whole = ca.Function("h", [tr.z, tr.parameters, lam], [ca.hessian(lagrangian, tr.z)[0]])
    rng = np.random.default_rng(2)
    for _ in range(2):
        z = rng.normal(size=tr.nz) * 0.3
        par = rng.uniform(0.5, 1.5, tr.nx + tr.np)
        mult = rng.normal(size=tr.ng)
        *_, hess = fun.evaluate(z, par, mult)
        want = whole(z, par, mult).full()
        assert np.max(np.abs(want)) > 1.0  # a Hessian with curvature, not zeros
        np.testing.assert_allclose(hess.dense(), want, rtol=0, atol=1e-11 * np.max(np.abs(want)))
        v = rng.normal(size=(tr.nz, 3))
        np.testing.assert_allclose(hess @ v, want @ v, rtol=0, atol=1e-10 * np.abs(want).max())


def test_the_reduced_hessian_is_made_positive_as_its_eigenvalues_say():
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    floor, damping = 1e-4, 0.5
    # curved (above the floor), with a slack's zero row, below the floor, negative
    for w in ([3.0, 2.0, 1.0, 0.5, 0.2, 1e-2], [3.0, 2.0, 1.0, 0.5, 0.2, 0.0],
              [3.0, 2.0, 1.0, 0.5, 0.2, 1e-6], [3.0, -2.0, 1.0, 1e-6, -1e-7, 0.0]):  # fmt: skip
        basis = q.copy()
        if w[-1] == 0.0:  # an eigenvector along a coordinate: the zero row of a slack
            basis[:, :5], _ = np.linalg.qr(np.vstack([q[:5, :5], np.zeros((1, 5))]))
            basis[:, 5] = np.eye(6)[5]
        h = (basis * np.array(w)) @ basis.T
        h[0, 1] += 1e-9  # not quite symmetric: symmetrized first
        got = solvers._positive(h, floor, damping)
        want = (basis * (np.maximum(np.abs(w), floor) + damping)) @ basis.T
        np.testing.assert_allclose(got, want, atol=1e-9)


def test_mirroring_decomposes_the_curved_rows_alone_and_floors_the_zero_ones():
    # A racing-sized reduced Hessian: negative eigenvalues, a pair within the floor, one at
    # it, a cluster of equal ones (the partial decomposition must not split it wrongly),
    # and 15 slacks' rows and columns exactly zero, scattered.
    rng = np.random.default_rng(7)
    n, curved = 41, np.sort(rng.choice(41, 26, replace=False))
    q = np.zeros((n, n))
    q[np.ix_(curved, np.arange(26))], _ = np.linalg.qr(rng.normal(size=(26, 26)))
    q[np.setdiff1d(np.arange(n), curved), np.arange(26, n)] = 1.0  # the zero rows' vectors
    floor, damping = 1e-4, 3e-3
    w = np.concatenate([[-40.0, -2.0, -2.0, -1e-3, 1e-6, 1e-4], rng.uniform(1e-3, 50.0, 20),
                        np.zeros(15)])  # fmt: skip
    h = (q * w) @ q.T
    assert np.count_nonzero(h.any(axis=0)) == 26
    want = (q * (np.maximum(np.abs(w), floor) + damping)) @ q.T
    for few in (False, True):  # the whole decomposition, or the eigenpairs under the floor
        np.testing.assert_allclose(solvers._mirrored(h, floor, damping, few), want, atol=1e-11)
    got = solvers._positive(h, floor, damping, active=np.zeros((0, n)))
    np.testing.assert_allclose(got, want, atol=1e-11)
    assert np.linalg.eigvalsh(got).min() >= floor + damping - 1e-12
    # No zero row: the whole matrix decomposed.
    full = h + np.diag(np.where(h.any(axis=0), 0.0, 5.0))
    want = (q * (np.maximum(np.abs(np.where(w == 0.0, 5.0, w)), floor) + damping)) @ q.T
    np.testing.assert_allclose(solvers._mirrored(full, floor, damping), want, atol=1e-11)


def test_negative_curvature_the_active_constraints_explain_is_convexified_along_them():
    h = np.diag([2.0, -1.0, 3.0])
    # The active row holds the negative direction: h + 10 |w_min| a a', exact where a y is fixed.
    got = solvers._positive(h, 1e-4, 0.0, active=np.array([[0.0, 2.0, 0.0]]))
    np.testing.assert_allclose(got, np.diag([2.0, 9.0, 3.0]), atol=1e-12)
    # An active row elsewhere leaves it negative: then mirrored, as without active rows.
    got = solvers._positive(h, 1e-4, 0.0, active=np.array([[1.0, 0.0, 0.0]]))
    np.testing.assert_allclose(got, np.diag([12.0, 1.0, 3.0]), atol=1e-12)
    np.testing.assert_allclose(solvers._positive(h, 1e-4, 0.0), np.diag([2.0, 1.0, 3.0]))


def pendulum() -> OcpDefinition:
    """A swing-up: dynamics nonlinear enough that one or two SQP steps from the pendulum
    held stay off them."""
    return OcpDefinition(
        states=("th", "om"),
        controls=("u",),
        parameters=("th_ref",),
        dynamics=lambda x, u, p, t: ca.vertcat(x[1], -3.0 * ca.sin(x[0]) + u[0]),
        stage_cost=lambda x, u, p, t: (x[0] - p[0]) ** 2 + 0.1 * u[0] ** 2,
        layout=LAYOUT,
        bounds={"u": (-4.0, 4.0)},
    )


def test_a_stopped_solve_s_iterate_is_restored_onto_the_dynamics_with_its_controls_held():
    nmpc = Nmpc(pendulum(), solver="sqp-daqp", control_period=0.1)
    tr, fun = nmpc.transcription, nmpc.solver._fun

    def stopped(x0, iterations, restore):
        rti = dataclasses.replace(nmpc.solver.real_time(iterations), restore=restore)
        rti._fun = fun
        x0 = np.array(x0)
        lbg, ubg = tr.constraint_bounds(x0)
        z0 = tr.from_coefs(tr.hold(x0))
        return rti.solve(z0, np.zeros(tr.ng), np.concatenate([x0, [0.0]]), lbg, ubg)

    for x0, iterations in (([2.5, 0.0], 2), ([1.5, 2.0], 1), ([1.5, 2.0], 2), ([3.0, -1.0], 2)):
        left, restored = stopped(x0, iterations, 0), stopped(x0, iterations, 3)
        assert left.status == SolveStatus.FAILED and left.violation > solvers.RTI_TOL_FEAS
        assert restored.status == SolveStatus.ITERATION_LIMIT
        assert restored.violation <= solvers.RTI_TOL_FEAS < left.violation
        np.testing.assert_array_equal(restored.z[fun.free], left.z[fun.free])
        assert restored.restored and not left.restored
    # Where a correction would not lower the violation, the iterate stays as it was.
    left, restored = stopped([2.5, 0.0], 1, 0), stopped([2.5, 0.0], 1, 3)
    assert restored.status == left.status == SolveStatus.FAILED and not restored.restored
    np.testing.assert_array_equal(restored.z, left.z)


def test_the_start_s_projection_is_the_shortest_move_onto_the_linearized_equalities():
    # A start off the swing-up's dynamics (held, then moved by hand): the move holds the
    # linearized equalities, is the least-norm one (any other differs by a null-space
    # vector, orthogonal to it), and leaves the coefficients held at 0 where they are.
    lowered = dataclasses.replace(pendulum(), control_orders={"u": LAYOUT.order - 1})
    nmpc = Nmpc(lowered, solver="sqp-daqp", control_period=0.1)
    tr, fun = nmpc.transcription, nmpc.solver._fun
    x0 = np.array([1.5, 2.0])
    z = tr.from_coefs(tr.hold(x0)) + 0.3 * np.random.default_rng(0).standard_normal(tr.nz)
    z[tr.fixed_coefficients()] = 0.0
    par = np.concatenate([x0, [0.0]])
    lbg, _ = tr.constraint_bounds(x0)
    move = fun.projection(z, par, lbg)
    ne = fun.n_eq
    _, _, g, jac_eq, _ = fun.evaluate(z, par, np.zeros(tr.ng))
    jac_eq, rhs = jac_eq.copy(), lbg[:ne] - g[:ne]
    assert np.max(np.abs(rhs)) > 0.1  # off the equalities to begin with
    np.testing.assert_allclose(jac_eq @ move, rhs, atol=1e-9)
    shortest = np.zeros(tr.nz)
    shortest[fun.movable] = np.linalg.lstsq(jac_eq[:, fun.movable], rhs, rcond=None)[0]
    np.testing.assert_allclose(move, shortest, atol=1e-9)
    assert np.isin(tr.fixed_coefficients(), fun.movable).sum() == 0
    np.testing.assert_array_equal(np.delete(move, fun.movable), 0.0)
    # The SQP that projects its start converges to the same plan.
    projecting = dataclasses.replace(nmpc.solver, project_start=1e-3)
    projecting._fun = fun
    ubg = tr.constraint_bounds(x0)[1]
    plain, projected = (
        s.solve(z, np.zeros(tr.ng), par, lbg, ubg) for s in (nmpc.solver, projecting)
    )
    assert plain.status == projected.status == SolveStatus.SOLVED
    np.testing.assert_allclose(projected.z, plain.z, atol=1e-3)


def test_controls_of_a_lower_order_hold_their_top_coefficients_at_zero():
    lowered = dataclasses.replace(pendulum(), control_orders={"u": LAYOUT.order - 1})
    plain = Nmpc(pendulum(), solver="sqp-daqp", control_period=0.1)
    low = Nmpc(lowered, solver="sqp-daqp", control_period=0.1)
    rescue = Nmpc(lowered, solver="ipopt", control_period=0.1)
    assert low.transcription.ng == plain.transcription.ng + LAYOUT.n_sections  # one control
    u = lowered.variables.index("u")
    for x0 in ([0.3, 0.5], [1.0, -1.0], [2.0, 0.0]):
        wide, plan, ipopt = (n.solve(x0, [0.0]) for n in (plain, low, rescue))
        assert wide.status == plan.status == ipopt.status == SolveStatus.SOLVED
        assert np.max(np.abs(wide.coefs[u, :, -1])) > 1e-5  # the layout's order uses it
        np.testing.assert_allclose(plan.coefs[u, :, -1], 0.0, atol=1e-12)
        assert np.max(np.abs(plan.coefs[:u, :, -1])) > 1e-3  # the states keep theirs
        np.testing.assert_allclose(plan.coefs, ipopt.coefs, atol=1e-4)
        lbg, ubg = low.transcription.constraint_bounds(np.array(x0))
        g = low.solver._fun.objective(low.transcription.from_coefs(plan.coefs), [*x0, 0.0])[1]
        assert solvers.violation(g, lbg, ubg) <= low.solver.tol_feas  # the dynamics too
    for orders in ({"u": -1}, {"u": LAYOUT.order}, {"th": 2}):
        with pytest.raises(ProblemError, match="control_orders"):
            dataclasses.replace(pendulum(), control_orders=orders)


def test_a_rate_of_the_lower_order_drives_its_state_between_the_collocation_points_too():
    # v' = a: at the layout's order the plan holds it at the collocation points alone, and
    # the plan moved on by one control period starts off it; one order lower, everywhere.
    t = np.linspace(0.0, LAYOUT.horizon, 401)
    gaps = {}
    for orders in ({}, {"a": LAYOUT.order - 1}):
        nmpc = Nmpc(double_integrator(control_orders=orders), solver="sqp-daqp", control_period=0.1)
        plan = nmpc.solve([0.0, 0.5], [1.0])
        assert plan.status == SolveStatus.SOLVED
        v, a = plan.coefs[1], plan.coefs[2]
        rate = decode(LAYOUT, v, t, derivative=1)
        gaps[len(orders)] = np.max(np.abs(rate - decode(LAYOUT, a, t)))
    assert gaps[0] > 1e-3 and gaps[1] < 1e-9, gaps


def test_an_accepted_restored_plan_goes_through_the_fallback_rule_and_no_other_does():
    ruled = []

    def rule(coefs):
        ruled.append(coefs + 1.0)
        return ruled[-1]

    for start, restored in (([0.3, 0.5], False), ([1.0, 2.0], True)):
        ruled.clear()
        nmpc = Nmpc(pendulum(), solver="sqp-daqp", control_period=0.1, real_time=1, fallback=rule)
        assert nmpc.solve([0.0, 0.0], [0.0]).status == SolveStatus.SOLVED and not ruled
        plan = nmpc.solve(start, [0.0])  # one SQP iteration from the shifted plan
        assert plan.status == SolveStatus.ITERATION_LIMIT and not plan.fallback
        assert len(ruled) == int(restored)
        if restored:
            assert plan.coefs is ruled[0]


def test_the_damping_grows_after_cut_steps_and_decays_after_full_ones():
    step = solvers._next_damping
    d = solvers.DAMPING
    assert step(0.0, 0.125, 0.1, d) == d and step(d, 0.125, 0.1, d) == 10 * d
    assert step(10 * d, 0.5, 0.1, d) == 10 * d  # a step cut by half keeps it
    # The default: a tenth after each full step, zero once under DAMPING.
    assert step(100 * d, 1.0, 0.1, d) == pytest.approx(10 * d)
    assert step(d, 1.0, 0.1, d) == 0.0
    # Racing's: halved, so a few full steps in a row keep some of it.
    dampings = [10 * d]
    while dampings[-1] > 0.0:
        dampings.append(step(dampings[-1], 1.0, 0.5, 1e-4))
    assert dampings[1:4] == pytest.approx([5 * d, 2.5 * d, 1.25 * d])
    assert 1e-4 <= dampings[-2] < 2e-4 and len(dampings) == 11
    assert racing.SQP_OPTIONS["damping_decay"] == 0.5


def test_solver_options_of_the_nmpc_reach_its_budgeted_and_real_time_solvers():
    for floor in (1e-3, 1e-5):
        options = {"hessian_floor": floor, "max_iter": 7, "convexify": False}
        nmpc = Nmpc(double_integrator(), "sqp-daqp", 0.1, budget=0.01, solver_options=options)
        assert nmpc.solver.hessian_floor == nmpc._warm.hessian_floor == floor
        assert nmpc.solver.max_iter == nmpc._warm.max_iter == 7
        # A stopped solve must end near its constraints: the budgeted one convexifies.
        assert not nmpc.solver.convexify and nmpc._warm.convexify
    rti = Nmpc(double_integrator(), "sqp-daqp", 0.1, real_time=2, solver_options={"tol_cost": 1e-4})
    assert rti._warm.max_iter == 2 and rti._warm.tol_cost == rti.solver.tol_cost == 1e-4
    assert Nmpc(double_integrator(), "sqp-daqp", 0.1).solver.convexify  # on by default
    with pytest.raises(ValueError, match="no setting 'max_iterations'"):
        Nmpc(double_integrator(), "sqp-daqp", 0.1, solver_options={"max_iterations": 3})


def test_the_second_order_correction_holds_the_curved_inequalities_where_the_step_ends():
    # Linear dynamics and a curved path constraint: a full step along its edge leaves it,
    # and moving the states alone onto the (linear) dynamics cannot bring it back.
    def path(x, u, p, t):
        return ca.vertcat(0.8 - x[1] ** 2 - 0.5 * x[0] ** 2)

    options = {"trusted_step": -1.0}  # every step through the merit test
    nmpc = Nmpc(double_integrator(path), "sqp-daqp", 0.1, solver_options=options)
    fun, ne = nmpc.solver._fun, nmpc.solver._fun.n_eq
    steps = []

    def spy(self, z, dz, f0, g, mu, width, par, lbg, ubg, model):
        _, g_full = fun.objective(z + dz, par)
        soc = self._corrected(model, dz, g_full, lbg, ubg)
        if soc is not None:
            states_only = dz + fun.correction(lbg, g_full)
            # The corrected step holds the constraints linearized where the full one ended.
            linear = g_full[ne:] + model.a_in @ (soc - dz)
            assert solvers.violation(linear, lbg[ne:], ubg[ne:]) < 1e-9
            ends = [fun.objective(z + d, par)[1] for d in (dz, soc, states_only)]
            steps.append([solvers.violation(e[ne:], lbg[ne:], ubg[ne:]) for e in ends])
        return step_length(self, z, dz, f0, g, mu, width, par, lbg, ubg, model)

    step_length = solvers.Sqp._step_length
    solvers.Sqp._step_length = spy
    try:
        plan = nmpc.solve([0.0, 0.0], [1.0])
    finally:
        solvers.Sqp._step_length = step_length
    assert plan.status == SolveStatus.SOLVED
    broken = [s for s in steps if s[0] > 1e-3]  # full steps that left the path constraint
    assert len(broken) >= 2
    for full, corrected, states_only in broken:
        assert corrected < 1e-3 * full and states_only > 0.5 * full


def test_the_funnel_takes_a_cheaper_step_the_merit_rejects_only_in_a_converging_solve():
    nmpc = Nmpc(double_integrator(), "sqp-daqp", 0.1, budget=0.01, real_time=0)
    sqp = nmpc.solver
    lbg, ubg = np.zeros(3), np.zeros(3)
    g0, g1 = np.array([0.0, 1e-4, 0.0]), np.array([0.0, 5e-3, 0.0])  # the step raises it
    merit0 = 1.0 + 1e3 * solvers._l1(g0, lbg, ubg)  # a large penalty: the merit rejects it
    assert 0.9 + 1e3 * solvers._l1(g1, lbg, ubg) > merit0
    assert sqp.funnel == 1e-2
    assert sqp._accept(0.9, g1, 1.0, merit0, 1e3, sqp.funnel, lbg, ubg)  # cheaper, inside
    assert not sqp._accept(1.1, g1, 1.0, merit0, 1e3, sqp.funnel, lbg, ubg)  # dearer
    assert not sqp._accept(0.9, 3 * g1, 1.0, merit0, 1e3, 1e-2, lbg, ubg)  # outside it
    assert not sqp._accept(0.9, g1, 1.0, merit0, 1e3, None, lbg, ubg)  # no funnel
    # A solve that may stop short must end near its constraints: no funnel there; and
    # one stopped by time spends none of it on the correction's QP.
    assert nmpc._warm.funnel is None and sqp.real_time(2).funnel is None
    assert sqp.qp_correction and sqp.real_time(2).qp_correction
    assert not nmpc._warm.qp_correction
    # The funnel changes the path to the solution, not the solution.
    plans = []
    for funnel in (None, 1e-2):
        n = Nmpc(pendulum(), "sqp-daqp", 0.1, solver_options={"funnel": funnel})
        plans.append(n.solve([2.5, 0.0], [0.0]))
    assert all(p.status == SolveStatus.SOLVED for p in plans)
    np.testing.assert_allclose(plans[0].coefs, plans[1].coefs, atol=1e-3)


def test_a_qp_of_the_same_matrices_keeps_daqp_s_setup_and_finds_the_same_steps(monkeypatch):
    """The QPs of a solve with a curved path constraint (every step through the merit test,
    so second-order corrections re-solve each step's QP with its h and A) solved again in
    turn by one `DaqpQp`, which keeps DAQP's setup for a QP of the same arrays, and each by
    a new one: the same outcomes, infeasible ones included, and the same steps in the same
    active-set changes."""

    def path(x, u, p, t):
        return ca.vertcat(0.8 - x[1] ** 2 - 0.5 * x[0] ** 2)

    options = {"trusted_step": -1.0, "frozen": False}
    nmpc = Nmpc(double_integrator(path), "sqp-daqp", 0.1, solver_options=options)
    qps, solve = [], solvers.DaqpQp.solve

    def recorded(self, *qp):
        qps.append(qp)
        return solve(self, *qp)

    monkeypatch.setattr(solvers.DaqpQp, "solve", recorded)
    assert nmpc.solve([0.0, 0.0], [1.0]).status == SolveStatus.SOLVED
    monkeypatch.undo()
    n, m = qps[0][2].shape[1], qps[0][2].shape[0]
    kept = solvers.DaqpQp()
    kept.prepare(n, m)
    updates: list = []
    daqp = kept._daqp  # each new setup's workspace counted
    kept._daqp = type("CountedDaqp", (), {"Model": lambda: _Counted(daqp.Model(), updates)})
    again = [kept.solve(*qp) for qp in qps]
    fresh = []
    for qp in qps:
        one = solvers.DaqpQp()
        one.prepare(n, m)
        fresh.append(one.solve(*qp))
    assert len(updates) >= 2
    assert any(r.infeasible for r in fresh)
    for a, b in zip(again, fresh, strict=True):
        assert (a.ok, a.infeasible) == (b.ok, b.infeasible)
        if b.ok:  # (an infeasible one is found so in the setup, or after changes)
            assert a.iterations == b.iterations
            np.testing.assert_allclose(a.y, b.y, rtol=0, atol=1e-12)
            np.testing.assert_allclose(a.lam, b.lam, rtol=0, atol=1e-9)


class _Counted:
    """A DAQP model whose updates are counted (calls pass through)."""

    def __init__(self, model, updates: list):
        self._inner, self._updates = model, updates

    def update(self, **data):
        self._updates.append(data)
        return self._inner.update(**data)

    def __getattr__(self, name):
        return getattr(self._inner, name)

    def __setattr__(self, name, value):
        if name in ("_inner", "_updates"):
            object.__setattr__(self, name, value)
        else:
            setattr(self._inner, name, value)
