"""Our own AVP NMPC driven step by step as an outside controller would drive its own: every
solve is sent to a live run of the ExAMPC API as it happens, and what the service expects
of the next solve comes back before it.

    exampc api &
    python examples/live_nmpc.py --url http://127.0.0.1:8000 --token "$EXAMPC_API_TOKEN"

Without --dataset the run declares a dataset with the NMPC's schema (its features, KPIs,
planned variables and layout). With the id of an AVP dataset on which a KPI monitor and an
approximate NMPC were trained, each answer carries their forecast, in-domain flag and plan.
"""

from __future__ import annotations

import argparse

from exampc.client import LiveRun
from exampc.logformat import ClosedLoopLog
from exampc.scenarios import avp


class Controller:
    """The closed loop's step callback: opens the live run on the first solve, then sends
    each solve (features seen, plan, KPIs, plant state) and prints the answer."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args, self.run = args, None

    def declaration(self, row: ClosedLoopLog) -> dict:
        return {
            "name": f"live AVP seed {self.args.seed}",
            "features": list(row.feature_names),
            "kpis": list(row.kpis),
            "variables": list(row.variables),
            "layout": row.layout.to_dict(),
            "extra": list(row.extra),
            "control_period": avp.CONTROL_PERIOD,
        }

    def step(self, row: ClosedLoopLog) -> None:
        if self.run is None:
            dataset = self.args.dataset or self.declaration(row)
            self.run = LiveRun(self.args.url, self.args.token, dataset, budget=self.args.budget)
            print(f"live run {self.run.run_id} of dataset {self.run.dataset['id']}")
        answer = self.run.send(
            dict(zip(row.feature_names, row.features[0].tolist(), strict=True)),
            row.coefs[0],
            {k: float(v[0]) for k, v in row.kpis.items()},
            t=float(row.t[0]),
            extra={k: float(v[0]) for k, v in row.extra.items()},
            with_plan=self.args.plan,
        )
        print(_line(float(row.t[0]), float(row.kpis["solve_time"][0]), answer), flush=True)


def _line(t: float, solve_time: float, answer: dict) -> str:
    expected = answer["expected"]
    kpis = expected["kpis"]
    ahead = (
        f"next: cost {kpis['cost']:.4g}, solve {1000 * kpis['solve_time']:.1f} ms, "
        f"in domain {expected['in_domain']}"
        if kpis
        else "next: no monitor"
    )
    alerts = ", ".join(sorted({a["kind"] for a in answer["alerts"]})) or "none"
    return (
        f"seq {expected['seq'] - 1}  t {t:6.2f} s  solve {1000 * solve_time:6.1f} ms  "
        f"{ahead}  alerts: {alerts}"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--url", default="http://127.0.0.1:8000", help="the API's base URL")
    parser.add_argument("--token", required=True, help="the API's EXAMPC_API_TOKEN")
    parser.add_argument("--dataset", type=int, help="stream into this dataset (default: declare)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the parking scenario")
    parser.add_argument("--duration", type=float, default=10.0, help="s of closed loop")
    parser.add_argument("--budget", type=float, help="solve-time budget, s")
    parser.add_argument("--plan", action="store_true", help="ask for the approximate plan")
    args = parser.parse_args(argv)
    controller = Controller(args)
    scenario = avp.sample_scenarios(1, args.seed)[0]
    log = avp.simulate(scenario, duration=args.duration, on_step=controller.step)
    reason = log.meta.get("end_reasons", {}).get(str(scenario.id), "duration")
    run = controller.run.finish(reason)
    print(f"run {run['id']} finished ({reason}): {run['n_instances']} instances stored")


if __name__ == "__main__":
    main()
