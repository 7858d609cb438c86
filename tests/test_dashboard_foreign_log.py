"""The dashboard on a user's own controller that is not a vehicle: a log of a cart on a rail
(double integrator, variables p, v, a; horizon 1 s of 10 intervals; 0.1 s control period)
from a multiple-shooting NMPC (CasADi, IPOPT; tests/fixtures_shooting.py) is uploaded in
the browser, models are trained from it, and every page shows it without an error box.
"""

from __future__ import annotations

import httpx
import pytest
from fixtures_dashboard import TOKEN, launch_dashboard, run_jobs, start_api, stop, wait_http
from fixtures_shooting import simulate_runs
from test_dashboard_browser import (  # noqa: F401  (browser and page are fixtures)
    browser,
    graph_with,
    page,
    pytestmark,
    shot,
    text_of,
    wait_for,
)

TRAININGS = {
    "approx": {"target": "trajectory", "algo": "forest"},
    "monitor": {"target": "kpi", "algo": "forest", "kpis": ["cost", "solve_time"]},
    "symbolic": {"target": "kpi", "algo": "symbolic", "kpis": ["cost"]},
    # the newest, so the live page takes it: its lookahead feeds it its own forecasts ahead
    "previous": {
        "target": "kpi",
        "algo": "forest",
        "kpis": ["cost", "solve_time"],
        "previous_kpis": True,
    },
}


@pytest.fixture(scope="module")
def cart(tmp_path_factory):
    """The API on an empty store and the dashboard on it; the cart's log as a CSV file."""
    data_dir = tmp_path_factory.mktemp("cart-store")
    api, api_url = start_api(data_dir)
    dashboard, url = launch_dashboard(data_dir, api_url)
    try:
        log = data_dir / "cart-nmpc.csv"
        simulate_runs().to_csv(log, index=False)
        wait_http(url + "/", dashboard)
        yield api_url, url, log, data_dir
    finally:
        stop(dashboard)
        stop(api)


def assert_no_error_box(driver, where: str) -> None:
    shown = text_of(driver, ".message-error")
    assert not shown, f"{where}: {shown}"


def test_a_non_vehicle_log_is_uploaded_trained_and_shown_on_every_page(cart, page):  # noqa: F811
    from selenium.webdriver.common.by import By

    api_url, url, log, data_dir = cart
    page.get(url + "/upload")
    step = wait_for(page, lambda d: d.find_elements(By.ID, "up-ol-step"), "the step field")
    step[0].send_keys("0.1")
    page.find_element(By.CSS_SELECTOR, "#up-file input[type=file]").send_keys(str(log))
    accepted = wait_for(page, lambda d: text_of(d, "#up-accepted"), "the accepted upload")
    # the layout the samples support, said with its reason; the held control's fit error
    assert "over 1 s as 2 sections of order 3 (chosen: sections=2, order=3" in accepted
    assert "a " in accepted and "(held: against its step function)" in accepted
    shot(page, "cart-upload")
    datasets = httpx.get(f"{api_url}/datasets").json()["items"]
    (dataset,) = datasets
    assert dataset["meta"]["control_period"] == 0.1

    client = httpx.Client(base_url=api_url, headers={"Authorization": f"Bearer {TOKEN}"})
    jobs = [
        client.post("/models", json={"dataset_id": dataset["id"], **body}).json()["id"]
        for body in TRAININGS.values()
    ]
    run_jobs(data_dir)
    for job_id in jobs:
        job = client.get(f"/jobs/{job_id}").json()
        assert job["status"] == "done", job

    page.get(url + "/")
    listed = wait_for(page, lambda d: dataset["name"] in text_of(d, "#ov-datasets"), "the dataset")
    assert listed and "monitor_forest" in wait_for(
        page, lambda d: text_of(d, "#ov-models"), "models"
    )
    assert_no_error_box(page, "overview")
    shot(page, "cart-overview")

    monitors = httpx.get(f"{api_url}/models", params={"kind": "monitor_forest"}).json()["items"]
    takes = [any(n.startswith("prev_kpi_") for n in m["params"]["feature_names"]) for m in monitors]
    assert takes == [True, False]
    page.get(f"{url}/live?dataset={dataset['id']}")
    counts = graph_with(page, "lm-solve-time", "measured", 5)
    chosen = page.find_element(By.ID, "lm-monitor").text
    assert f"#{monitors[0]['id']}" in chosen, chosen
    assert "lookahead forecast" in counts  # asked within the 1 s horizon, so answered
    budget = page.find_element(By.ID, "lm-budget").get_attribute("value")
    assert float(budget) == 100.0  # ms: the log's control period
    assert_no_error_box(page, "live monitor")
    shot(page, "cart-live")

    page.get(f"{url}/approx?dataset={dataset['id']}")
    plans = graph_with(page, "ap-plans", "NMPC", 50)
    assert any(name.startswith("forest #") for name in plans)
    assert_no_error_box(page, "approximate NMPC")
    status = text_of(page, "body")
    assert "horizon 1 s" in status and "a: held over each interval in the log" in status
    shot(page, "cart-approx")

    page.get(url + "/explanations")
    graph_with(page, "ex-left-beeswarm", points=50)
    assert "input_p_error" in text_of(page, "#ex-left") or "p_error" in text_of(page, "body")
    assert_no_error_box(page, "explanations")
    shot(page, "cart-explanations")

    page.get(url + "/formulas")
    graph_with(page, "fo-pareto", "formulas", 2)
    assert_no_error_box(page, "formulas")
    shot(page, "cart-formulas")
