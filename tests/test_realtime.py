"""The NMPC as a real-time controller: the AVP OCP's soft constraints keep the hard
solution where there is one and give a plan where there is none; solves run with the
math libraries at one thread whatever the environment; the logged step time covers the
whole control step, with its CPU time beside it."""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from exampc.logformat import SolveStatus
from exampc.nmpc import ACCEPTED, Nmpc, codegen, solvers
from exampc.scenarios import avp
from exampc.vehicle import PlantState
from tests.test_nmpc import double_integrator


def avp_instance(obstacle_s: float, obstacle_w: float, speed: float):
    """x0 and p of the car at `speed` m/s on a straight aisle with one parked car poking in
    at obstacle_s m ahead and obstacle_w m to the side."""
    base = avp.sample_scenarios(1, 11, short=True)[0]
    parked = avp.Obstacle("static", obstacle_s, obstacle_w, 2.2, 0.9)
    scenario = dataclasses.replace(base, obstacles=(parked,), w0=0.0)
    start = avp.start_state(scenario)
    measured = PlantState(start.x, start.y, start.psi, speed)
    obs = avp.AvpTask(scenario, avp.TUNINGS["baseline"]).observe(0.0, measured, np.zeros(2))
    return obs.x0, obs.params


@pytest.fixture(scope="module")
def avp_ipopt():
    return {soft: Nmpc(avp.avp_ocp(soft=soft), "ipopt", avp.CONTROL_PERIOD) for soft in (1, 0)}


def test_the_soft_avp_ocp_has_the_hard_solution_where_the_hard_one_is_feasible(avp_ipopt):
    # The parked car 10 m ahead, 2.6 m to the side: the car must swerve, and the barrier binds.
    x0, p = avp_instance(10.0, 2.6, 3.0)
    soft, hard = (avp_ipopt[k] for k in (1, 0))
    for nmpc in (soft, hard):
        nmpc.reset()
    plans = soft.solve(x0, p), hard.solve(x0, p)
    assert all(plan.status == SolveStatus.SOLVED for plan in plans)
    rows = hard.transcription.rows
    assert np.max(np.abs(hard._lam[rows.path])) > 1e-2  # a barrier is active
    assert plans[0].slack < 1e-6 and plans[1].slack == 0.0
    np.testing.assert_allclose(plans[0].coefs, plans[1].coefs, atol=1e-3)
    assert plans[0].cost == pytest.approx(plans[1].cost, rel=1e-4)


def test_the_soft_avp_ocp_plans_from_a_state_that_already_breaks_a_barrier(avp_ipopt):
    # The car already inside the parked car's barrier ellipse, at speed: no hard plan.
    x0, p = avp_instance(2.0, 0.5, 4.0)
    soft, hard = (avp_ipopt[k] for k in (1, 0))
    for nmpc in (soft, hard):
        nmpc.reset()
    assert hard.solve(x0, p).status not in ACCEPTED
    plan = soft.solve(x0, p)
    assert plan.status == SolveStatus.SOLVED and not plan.fallback
    assert plan.slack > 1e-3  # the barrier is broken, by the slack, and the plan exists


PROBE = textwrap.dedent(
    """
    import json, os
    import threadpoolctl
    from exampc.nmpc import solvers
    from exampc.scenarios import avp

    inside = []
    solve = solvers.Sqp.solve

    def probe(self, *args):  # the thread limits in force while the SQP runs
        inside.extend(i["num_threads"] for i in threadpoolctl.threadpool_info())
        return solve(self, *args)

    solvers.Sqp.solve = probe
    log = avp.simulate(avp.sample_scenarios(1, 11, short=True)[0], duration=0.3)
    outside = [i["num_threads"] for i in threadpoolctl.threadpool_info()]
    print(json.dumps({"inside": inside, "outside": outside, "steps": len(log),
                      "env": os.environ.get("OMP_NUM_THREADS")}))
    """
)


def test_solves_run_single_threaded_with_the_thread_count_unset():
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    done = subprocess.run(
        [sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-2000:]
    seen = json.loads(done.stdout.strip().splitlines()[-1])
    assert seen["env"] is None and seen["steps"] == 6
    assert seen["inside"] and set(seen["inside"]) == {1}
    if (os.cpu_count() or 1) > 1:  # the limit is the controller's: outside its solves, none
        assert max(seen["outside"]) > 1


def test_the_step_time_covers_building_the_bounds_and_the_cpu_time_is_beside_it(monkeypatch):
    nmpc = Nmpc(double_integrator(), solver="sqp-daqp", control_period=0.1)
    build = nmpc.transcription.constraint_bounds

    def slow_bounds(*args):
        time.sleep(0.05)  # a sleep is wall time but no CPU time
        return build(*args)

    monkeypatch.setattr(nmpc.transcription, "constraint_bounds", slow_bounds)
    plan = nmpc.solve([0.0, 0.0], [1.0])
    assert plan.status == SolveStatus.SOLVED
    assert plan.solve_time >= 0.05
    assert 0 < plan.solve_cpu < plan.solve_time - 0.04
    assert plan.kpis()["solve_cpu"] == plan.solve_cpu


@pytest.fixture(scope="module")
def codegen_cache(tmp_path_factory):
    """A cache folder of compiled functions shared by this module's tests."""
    return tmp_path_factory.mktemp("codegen")


def test_compiled_functions_give_the_interpreted_plans_and_a_second_start_compiles_nothing(
    codegen_cache, monkeypatch
):
    monkeypatch.setenv("EXAMPC_CODEGEN_DIR", str(codegen_cache))
    ocp = double_integrator(soft_bounds={"v": 10.0})
    interpreted = Nmpc(ocp, "sqp-daqp", 0.1, codegen=False)
    built = Nmpc(ocp, "sqp-daqp", 0.1, codegen=True)
    libraries = sorted(codegen_cache.glob("*.so"))
    names = ["objective", "point_hessians", "sqp_step"]
    assert [p.name.split("-")[0] for p in libraries] == names
    first = None
    for x0 in ([0.0, 0.0], [0.1, 0.7], [0.3, 0.9]):  # the last breaks the soft bound on v
        plans = interpreted.solve(x0, [1.0]), built.solve(x0, [1.0])
        first = first or plans[1]
        assert plans[0].status == plans[1].status == SolveStatus.SOLVED
        assert plans[0].sqp_iter == plans[1].sqp_iter
        np.testing.assert_allclose(plans[1].coefs, plans[0].coefs, atol=1e-8)
    stamps = [p.stat().st_mtime_ns for p in libraries]

    def no_compiler(*args, **kwargs):
        raise AssertionError(f"compiled again: {args}")

    monkeypatch.setattr(codegen.subprocess, "Popen", no_compiler)
    again = Nmpc(ocp, "sqp-daqp", 0.1, codegen=True)
    assert sorted(codegen_cache.glob("*.so")) == libraries
    assert [p.stat().st_mtime_ns for p in libraries] == stamps
    np.testing.assert_allclose(again.solve([0.0, 0.0], [1.0]).coefs, first.coefs, atol=1e-8)


@pytest.mark.parametrize("compiler", ["no-such-cc", "false"])
def test_without_a_working_compiler_the_functions_stay_interpreted_with_a_warning(
    compiler, tmp_path, monkeypatch
):
    monkeypatch.setenv("EXAMPC_CODEGEN_DIR", str(tmp_path))
    monkeypatch.setenv("CC", compiler)  # none found, or one that fails
    with pytest.warns(codegen.CodegenWarning, match="interpreted"):
        nmpc = Nmpc(double_integrator(), "sqp-daqp", 0.1, codegen=True)
    assert nmpc.solve([0.0, 0.0], [1.0]).status == SolveStatus.SOLVED
    assert not list(tmp_path.glob("*.so"))


def test_a_budget_counts_wall_or_cpu_time():
    for clock in ("wall", "cpu"):
        nmpc = Nmpc(double_integrator(), "sqp-daqp", 0.1, budget=1e-9, budget_clock=clock)
        assert nmpc.solve([0.0, 0.0], [1.0]).sqp_iter > 1  # cold: not budgeted
        assert nmpc.solve([0.05, 0.3], [1.0]).sqp_iter == 1
    with pytest.raises(ValueError, match="clock"):
        Nmpc(double_integrator(), "sqp-daqp", 0.1, budget=0.01, budget_clock="sundial")


@pytest.fixture(scope="module")
def avp_steps():
    """Warm-started solves of an AVP closed loop (8 s of a seeded scenario), as handed to
    its SQP (without frozen iterations): (the NMPC, [(z, lam, par, lbg, ubg), ...])."""
    from exampc.closedloop import ClosedLoop
    from exampc.vehicle import AVP_PROTOTYPE, Plant

    nmpc = Nmpc(
        avp.avp_ocp(), "sqp-daqp", avp.CONTROL_PERIOD, warm_start="shift", bootstrap=True,
        rescue=False, solver_options={"frozen": False},
    )  # fmt: skip
    steps, solve = [], nmpc.solver.solve

    def recorded(*instance):
        steps.append(tuple(np.array(a, dtype=float) for a in instance))
        return solve(*instance)

    nmpc.solver.solve = recorded
    scenario = avp.sample_scenarios(1, 5)[0]
    task = avp.AvpTask(scenario, avp.TUNINGS["baseline"])
    ClosedLoop(Plant(AVP_PROTOTYPE), nmpc).run(task, avp.start_state(scenario), 8.0)
    del nmpc.solver.solve
    assert len(steps) >= 150
    return nmpc, steps


def test_a_frozen_iteration_reuses_the_last_model_and_converges_to_the_same_plans(
    avp_steps, monkeypatch
):
    """The recorded AVP steps solved with fresh iterations only, with frozen ones
    (`Sqp.frozen`: after a trusted step, the next reuses the Jacobian factors, null space
    and reduced Hessian, its gradient corrected by (J - J_frozen)' lam), and with frozen
    ones whose gradient is left uncorrected. Frozen iterations are a good share, never two
    in a row, and converge to the fresh plans; uncorrected, their fixed points are not the
    NLP's KKT points."""
    nmpc, steps = avp_steps
    sqp, fun = nmpc.solver, nmpc.solver._fun
    kinds: list[list[str]] = []  # per solve, each iteration's linearization
    evaluate, first_order = fun.evaluate, fun.first_order
    monkeypatch.setattr(fun, "evaluate", lambda *a: (kinds[-1].append("fresh"), evaluate(*a))[1])
    monkeypatch.setattr(
        fun, "first_order", lambda *a: (kinds[-1].append("frozen"), first_order(*a))[1]
    )

    def solved(frozen: bool) -> list:
        sqp.frozen, out = frozen, []
        for step in steps:
            kinds.append([])
            out.append(sqp.solve(*step))
        return out

    fresh = solved(False)
    assert all(k == "fresh" for solve in kinds for k in solve)
    kinds.clear()
    frozen = solved(True)
    counts = {k: sum(kind == k for solve in kinds for kind in solve) for k in ("fresh", "frozen")}
    assert counts["frozen"] >= 0.25 * (counts["fresh"] + counts["frozen"])
    assert not any(a == b == "frozen" for solve in kinds for a, b in itertools.pairwise(solve))
    assert [r.status for r in frozen] == [r.status for r in fresh]
    assert all(r.status in ACCEPTED for r in fresh)
    gap = np.array([np.max(np.abs(a.z - b.z)) for a, b in zip(fresh, frozen, strict=True)])
    assert np.max(gap) <= sqp.tol_step and np.median(gap) <= 1e-4
    assert sum(r.sqp_iter for r in frozen) <= 1.1 * sum(r.sqp_iter for r in fresh)
    monkeypatch.setattr(fun, "transposed_product", lambda nonzeros, lam: np.zeros(fun.nz))
    uncorrected = solved(True)
    off = np.array([np.max(np.abs(a.z - b.z)) for a, b in zip(fresh, uncorrected, strict=True)])
    # Uncorrected, a frozen step misses the KKT point by what the Jacobian moved times the
    # multipliers: it takes fresh iterations more to converge, and where it is the last
    # step, its plan ends farther off than the tolerance.
    assert sum(r.sqp_iter for r in uncorrected) >= 1.2 * sum(r.sqp_iter for r in frozen)
    assert np.max(off) > sqp.tol_step


def test_the_qp_of_the_rows_near_their_bounds_takes_the_whole_qp_s_steps(avp_steps, monkeypatch):
    """The recorded AVP steps solved with every inequality row in the QP, with the rows near
    their bounds (`Sqp.screen`, the default) and with almost none (rows left out that the
    QP's solution breaks join and it is solved again): the same statuses and plans to
    round-off. Without the check of the rows left out, the plans are not the same."""
    nmpc, steps = avp_steps
    sqp = nmpc.solver
    given: list[int] = []  # rows handed to each QP
    qp_solve = sqp.qp.solve
    monkeypatch.setattr(sqp.qp, "solve", lambda *qp: (given.append(len(qp[3])), qp_solve(*qp))[1])
    total = nmpc.transcription.ng - sqp._fun.n_eq

    def solved(screen) -> tuple[list, list[int]]:
        monkeypatch.setattr(sqp, "screen", screen)
        given.clear()
        return [sqp.solve(*step) for step in steps], list(given)

    whole, whole_rows = solved(None)
    assert set(whole_rows) == {total} and all(r.status in ACCEPTED for r in whole)
    near, near_rows = solved(0.5)
    few, few_rows = solved(1e-9)
    assert np.median(near_rows) <= 0.5 * total
    assert len(few_rows) > len(near_rows)  # rows broken joined, and the QPs were solved again
    for screened in (near, few):
        assert [r.status for r in screened] == [r.status for r in whole]
        gap = max(np.max(np.abs(a.z - b.z)) for a, b in zip(whole, screened, strict=True))
        assert gap <= 1e-8
    monkeypatch.setattr(solvers, "SCREEN_TOL", np.inf)  # the rows left out never checked
    unchecked, _ = solved(1e-9)
    # The SQP's next iteration sees the rows broken (their distance negative) and takes
    # them, so it recovers, but with steps that are not the QP's: more iterations, and
    # plans off by more than the SQP's tolerance.
    assert sum(r.sqp_iter for r in unchecked) > sum(r.sqp_iter for r in whole)
    gap = max(np.max(np.abs(a.z - b.z)) for a, b in zip(whole, unchecked, strict=True))
    assert gap > sqp.tol_step
