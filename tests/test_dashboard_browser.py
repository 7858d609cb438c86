"""The dashboard end to end, as a person uses it: headless Chromium (Debian's package,
driven by Selenium) on `exampc dashboard`, against the real API (uvicorn) on a store
seeded with a real small AVP campaign and models trained from it (tests/fixtures_dashboard.py).

Every page must render its graphs with data; the live monitor must grow and explain a
clicked instance; a bad upload must show its error; the browser console must stay clean.
Screenshots of every page go to tests/screenshots/ (git-ignored).
"""

from __future__ import annotations

import re
import shutil
import time
from pathlib import Path

import pytest
from fixtures_dashboard import (
    CHROMEDRIVER,
    CHROMIUM,
    TOKEN,
    free_port,
    launch_dashboard,
    seed,
    start_api,
    start_worker,
    stop,
    wait_http,
)
from fixtures_services import require

pytestmark = [pytest.mark.browser, pytest.mark.slow]

SCREENSHOTS = Path(__file__).parent / "screenshots"
WAIT_S = 30.0
WIDTH, HEIGHT = 1500, 1100  # px, the browser window


@pytest.fixture(scope="module", autouse=True)
def _chromium_installed():
    """Checked before the module's services start (autouse fixtures of a scope come first)."""
    missing = " or ".join(p for p in (CHROMIUM, CHROMEDRIVER) if not Path(p).exists())
    fix = "apt-get install chromium chromium-driver"
    require("Chromium", f"no {missing}; {fix}" if missing else None)


@pytest.fixture(scope="module")
def services(tmp_path_factory):
    """The API on a seeded store, the dashboard on that API, and a dashboard on an API that
    is down: (seeded, dashboard url, url of the one whose API is down)."""
    data_dir = tmp_path_factory.mktemp("dashboard-store")
    api, api_url = start_api(data_dir)
    dead_api = f"http://127.0.0.1:{free_port()}/api/v1"  # nothing listens there
    # both dashboards start while the store is seeded
    dashboards = [launch_dashboard(data_dir, api_url), launch_dashboard(data_dir, dead_api)]
    try:
        seeded = seed(api_url, data_dir)
        for process, url in dashboards:
            wait_http(url + "/", process)
        yield seeded, dashboards[0][1], dashboards[1][1]
    finally:
        for process, _ in dashboards:
            stop(process)
        stop(api)


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-dev-shm-usage",
        f"--window-size={WIDTH},{HEIGHT}",
        f"--user-data-dir={tmp_path_factory.mktemp('chromium-profile')}",
    ):
        options.add_argument(arg)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    driver.set_page_load_timeout(WAIT_S)
    SCREENSHOTS.mkdir(exist_ok=True)
    (SCREENSHOTS / ".gitignore").write_text("*\n")
    print(f"\nscreenshots in {SCREENSHOTS}")
    yield driver
    driver.quit()


@pytest.fixture
def page(browser):
    """The browser, with its console checked for errors after the test."""
    browser.get_log("browser")  # drop what earlier tests left
    yield browser
    errors = [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
    assert not errors, f"browser console errors: {errors}"


def wait_for(driver, condition, what: str, timeout: float = WAIT_S):
    """Poll condition(driver) until it returns something truthy; fail naming what was awaited."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition(driver)
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def trace_points(driver, graph_id: str) -> dict[str, int] | None:
    """Points per trace name of a rendered Plotly graph (None until it has drawn)."""
    return driver.execute_script(
        """
        const el = document.querySelector(`#${arguments[0]} .js-plotly-plot`);
        if (!el || !el._fullData) return null;
        const out = {};
        // _fullData: the traces with numpy's base64 arrays decoded
        el._fullData.forEach((t, i) => {
            out[t.name || ('trace ' + i)] = (t.x || t.y || []).length || 0;
        });
        return out;
        """,
        graph_id,
    )


def graph_with(driver, graph_id: str, trace: str | None = None, points: int = 1) -> dict:
    """Wait until the graph has a trace (any, or the named one) with at least `points` points."""

    def ready(d):
        counts = trace_points(d, graph_id) or {}
        if trace is None:
            return counts if any(n >= points for n in counts.values()) else None
        return counts if counts.get(trace, 0) >= points else None

    return wait_for(driver, ready, f"graph {graph_id} with {points} points in {trace or 'a trace'}")


def text_of(driver, css: str) -> str:
    from selenium.webdriver.common.by import By

    return " ".join(e.text for e in driver.find_elements(By.CSS_SELECTOR, css))


def shot(driver, name: str) -> None:
    """A screenshot of the whole page (the window grown to its height, then restored)."""
    time.sleep(0.5)  # let transitions and MathJax settle
    height = driver.execute_script("return document.documentElement.scrollHeight")
    driver.set_window_size(WIDTH, min(max(height + 200, HEIGHT), 4000))
    time.sleep(0.3)
    driver.save_screenshot(str(SCREENSHOTS / f"{name}.png"))
    driver.set_window_size(WIDTH, HEIGHT)


def test_overview_lists_datasets_models_and_jobs(services, page):
    seeded, url, _ = services
    page.get(url + "/")
    wait_for(page, lambda d: "AVP baseline" in text_of(d, "#ov-datasets"), "the datasets table")
    models = wait_for(page, lambda d: text_of(d, "#ov-models"), "the models table")
    for kind in ("approx_forest", "approx_net_resafe", "monitor_forest", "monitor_symbolic"):
        assert kind in models
    assert "coef_mse" in models  # key metrics shown
    assert "skill" in models  # beside each model, against the mean
    jobs = text_of(page, "#ov-jobs")
    assert "train" in jobs and "done" in jobs
    bars = page.execute_script("return document.querySelectorAll('#ov-jobs progress').length")
    assert bars >= len(seeded.models)
    shot(page, "overview")


def test_overview_starts_a_training_as_a_job(services, page):
    import httpx
    from selenium.webdriver.common.by import By

    seeded, url, _ = services
    page.get(url + "/")
    wait_for(page, lambda d: "AVP baseline" in text_of(d, "#ov-datasets"), "the datasets table")
    page.find_element(By.ID, "ov-train-dataset").click()  # Dash 4's dropdown: a button
    option = wait_for(
        page,
        lambda d: [
            o
            for o in d.find_elements(By.CSS_SELECTOR, ".dash-dropdown-option")
            if "AVP baseline" in o.text
        ],
        "the dataset in the dropdown",
    )
    option[0].click()
    page.find_element(By.ID, "ov-train-start").click()
    started = wait_for(page, lambda d: text_of(d, "#ov-train-result"), "the training's job")
    assert "Training started as job #" in started
    job_id = int(started.split("#")[1].split(";")[0])
    job = httpx.get(f"{seeded.api_url}/jobs/{job_id}").json()
    assert (job["kind"], job["params"]["dataset_id"]) == ("train", seeded.datasets["baseline"])
    wait_for(page, lambda d: f"#{job_id}" in text_of(d, "#ov-jobs"), "the job in the jobs table")
    # no worker runs it here: cancel it, so that later tests' worker takes only their own job
    auth = {"Authorization": f"Bearer {TOKEN}"}
    assert httpx.post(f"{seeded.api_url}/jobs/{job_id}/cancel", headers=auth).status_code == 200


def choose(driver, dropdown_id: str, text: str) -> None:
    """Pick the option containing text in a Dash 4 dropdown (a button opening a list)."""
    from selenium.webdriver.common.by import By

    driver.find_element(By.ID, dropdown_id).click()
    option = wait_for(
        driver,
        lambda d: [
            o for o in d.find_elements(By.CSS_SELECTOR, ".dash-dropdown-option") if text in o.text
        ],
        f"{text!r} in the dropdown {dropdown_id}",
    )
    option[0].click()


def test_overview_starts_a_racing_campaign_on_the_track_chosen(services, page):
    import httpx
    from selenium.webdriver.common.by import By

    seeded, url, _ = services
    page.get(url + "/")
    wait_for(page, lambda d: "AVP baseline" in text_of(d, "#ov-datasets"), "the datasets table")
    assert not page.find_element(By.ID, "ov-sim-track").is_displayed()  # parking: no track
    choose(page, "ov-sim-scenario", "racing")
    choose(page, "ov-sim-track", "track file")
    pasted = wait_for(
        page, lambda d: [e for e in d.find_elements(By.ID, "ov-sim-track-csv") if e.is_displayed()],
        "the track file's field",
    )  # fmt: skip
    pasted[0].send_keys("# x_m,y_m,w_tr_right_m,w_tr_left_m\n0,0,5,5\n10,0,5,five\n")
    page.find_element(By.ID, "ov-sim-start").click()
    refused = wait_for(page, lambda d: text_of(d, "#ov-sim-result .message-error"), "the 422")
    assert "Could not start the campaign" in refused and "row 3, column w_tr_left_m" in refused
    shot(page, "overview-track-refused")
    choose(page, "ov-sim-track", "of a seed")
    seed = wait_for(
        page, lambda d: [e for e in d.find_elements(By.ID, "ov-sim-track-seed") if e.is_enabled()],
        "the track seed field",
    )  # fmt: skip
    seed[0].clear()
    seed[0].send_keys("7")
    page.find_element(By.ID, "ov-sim-start").click()
    started = wait_for(page, lambda d: text_of(d, "#ov-sim-result .message-ok"), "the campaign")
    job_id = int(started.split("#")[1].split(";")[0])
    job = httpx.get(f"{seeded.api_url}/jobs/{job_id}").json()
    assert job["kind"] == "campaign"
    assert (job["params"]["scenario"], job["params"]["track"]) == ("racing", "builtin:7")
    assert "tuning" not in job["params"]  # racing's one tuning, its default
    # no worker runs it here: cancel it, so that later tests' worker takes only their own job
    auth = {"Authorization": f"Bearer {TOKEN}"}
    assert httpx.post(f"{seeded.api_url}/jobs/{job_id}/cancel", headers=auth).status_code == 200


def test_live_monitor_grows_and_explains_a_clicked_instance(services, page):
    from selenium.common.exceptions import StaleElementReferenceException
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    seeded, url, _ = services
    page.get(f"{url}/live?dataset={seeded.datasets['baseline']}")
    first = graph_with(page, "lm-solve-time", "measured", 2)
    # replayed at x5: a second later the run has grown
    grown = graph_with(page, "lm-solve-time", "measured", first["measured"] + 20)
    assert grown["forecast (before the solve)"] == grown["measured"]
    assert "lookahead forecast" in grown
    assert "budget" in text_of(page, "#lm-solve-time")
    graph_with(page, "lm-cost", "forecast (before the solve)", 2)
    shot(page, "live-monitor")

    def click_an_instance(d):
        # the graph redraws every second; a click that lands mid-redraw is repeated
        points = d.find_elements(By.CSS_SELECTOR, "#lm-cost .scatterlayer .trace path.point")
        if points:
            try:
                ActionChains(d).move_to_element(points[len(points) // 2]).click().perform()
            except StaleElementReferenceException:
                return None
        return d.find_elements(By.CSS_SELECTOR, "#lm-explained .js-plotly-plot")

    wait_for(page, click_an_instance, "the clicked instance's explanation")
    explained = text_of(page, "#lm-explained")
    assert "Instance #" in explained and "input_vx" in explained
    waterfalls = page.execute_script(
        "return [...document.querySelectorAll('#lm-explained .js-plotly-plot')]"
        ".filter(g => g.data && g.data[0].type === 'waterfall').length"
    )
    assert waterfalls == 2  # one per KPI of the monitor: cost and solve time
    page.execute_script("document.getElementById('lm-explanation').scrollIntoView()")
    shot(page, "live-monitor-explanation")


def test_live_monitor_follows_a_run_started_from_the_overview(services, page):
    import httpx
    from selenium.webdriver.common.by import By

    seeded, url, _ = services
    page.get(url + "/")
    duration = wait_for(page, lambda d: d.find_elements(By.ID, "ov-sim-duration"), "the form")[0]
    duration.clear()
    duration.send_keys("10")
    page.find_element(By.ID, "ov-live-start").click()
    link = wait_for(page, lambda d: d.find_elements(By.ID, "ov-live-link"), "the live run's link")
    job_id = int(link[0].get_attribute("href").split("job=")[1])
    job = httpx.get(f"{seeded.api_url}/jobs/{job_id}").json()
    assert (job["kind"], job["params"]["realtime"], job["params"]["duration"]) == ("live", True, 10)
    worker = start_worker(seeded.data_dir)
    try:
        link[0].click()  # the page waits for the job's first instances, then follows its run
        following = lambda d: "following" in text_of(d, "#lm-status")  # noqa: E731
        wait_for(page, following, "following the live run", timeout=120.0)  # a worker starting
        assert "dataset=" in page.current_url
        first = graph_with(page, "lm-solve-time", "measured", 1)["measured"]
        later = graph_with(page, "lm-solve-time", "measured", first + 20)["measured"]
        shot(page, "live-monitor-following")
        wait_for(page, lambda d: "run complete" in text_of(d, "#lm-status"), "the end of the run")
        assert worker.wait(timeout=60) == 0
        stored = httpx.get(f"{seeded.api_url}/jobs/{job_id}").json()["result"]["steps"]
        final = trace_points(page, "lm-solve-time")["measured"]
        assert first < later <= final == stored  # grew as it arrived, and nothing was missed
    finally:
        if worker.poll() is None:
            stop(worker)


def test_approximate_nmpc_shows_plans_hulls_and_mse_vs_resafe(services, page):
    seeded, url, _ = services
    page.get(f"{url}/approx?dataset={seeded.datasets['baseline']}")
    counts = graph_with(page, "ap-plans", "NMPC", 50)
    assert "NMPC hull" in counts
    # the newest forest, warm-started: drawn from the step's features and previous plan
    assert f"forest #{seeded.models['approx_forest_warm']}" in counts, counts
    # a later step of the run (not its first, which has no previous plan): the page handed
    # the model that plan, or it would say it started from its training mean
    status = text_of(page, "#ap-status")
    assert float(re.search(r"at t = ([0-9.]+) s", status).group(1)) > 0, status
    assert "started from its training mean" not in status, status
    assert any(name.startswith("net_resafe #") and "hull" in name for name in counts)
    compare = graph_with(page, "ap-compare")
    assert len(compare) == 3  # violating instances, coefficient MSE, skill
    shot(page, "approximate-nmpc")


def test_explanations_show_two_models_side_by_side(services, page):
    _, url, _ = services
    page.get(url + "/explanations")
    for side in ("left", "right"):
        graph_with(page, f"ex-{side}-beeswarm", points=50)
        graph_with(page, f"ex-{side}-dependence", points=50)
    notes = text_of(page, "#ex-left-note") + text_of(page, "#ex-right-note")
    assert "most of it is explained by" in notes
    shot(page, "explanations")


def test_formulas_show_pareto_front_latex_and_operating_region(services, page):
    from selenium.webdriver.common.by import By

    _, url, _ = services
    page.get(url + "/formulas")
    graph_with(page, "fo-pareto", "formulas", 2)
    wait_for(
        page,
        lambda d: d.find_elements(By.CSS_SELECTOR, "#fo-latex mjx-container"),
        "the formula typeset by MathJax",
    )
    region = graph_with(page, "fo-region")
    assert region
    assert "% of this grid keeps" in text_of(page, "#fo-region-note")
    shot(page, "formulas")


def test_upload_of_a_bad_file_shows_its_row_and_column(services, page, tmp_path):
    from selenium.webdriver.common.by import By

    _, url, _ = services
    bad = tmp_path / "bad-log.csv"
    bad.write_text(
        "run,t,input_vx,kpi_cost,kpi_solve_time\n0,0.0,1.0,2.0,0.01\n0,0.1,fast,2.1,0.01\n"
    )
    page.get(url + "/upload")
    field = wait_for(
        page,
        lambda d: d.find_elements(By.CSS_SELECTOR, "#up-file input[type=file]"),
        "the upload field",
    )
    field[0].send_keys(str(bad))
    refused = wait_for(page, lambda d: text_of(d, "#up-refused"), "the refusal")
    assert "bad-log.csv was refused" in refused
    assert "input_vx" in refused and "row" in refused
    shot(page, "upload-refused")


def test_upload_of_a_good_file_links_the_new_dataset(services, page, tmp_path):
    from selenium.webdriver.common.by import By

    seeded, url, _ = services
    good = tmp_path / "avp-copy.parquet"
    shutil.copy(seeded.files["baseline"], good)
    page.get(url + "/upload")
    field = wait_for(
        page,
        lambda d: d.find_elements(By.CSS_SELECTOR, "#up-file input[type=file]"),
        "the upload field",
    )
    field[0].send_keys(str(good))
    accepted = wait_for(page, lambda d: text_of(d, "#up-accepted"), "the accepted upload")
    assert "avp-copy.parquet is valid" in accepted
    link = page.find_element(By.CSS_SELECTOR, "#up-accepted a")
    assert "/live?dataset=" in link.get_attribute("href")
    shot(page, "upload-accepted")


def test_pages_say_so_when_the_api_is_down(services, page):
    _, _, url = services
    for path in ("/", "/live", "/approx", "/explanations", "/formulas"):
        page.get(url + path)
        shown = wait_for(page, lambda d: text_of(d, ".message-error"), f"the error on {path}")
        assert "does not answer" in shown
    shot(page, "api-down")


def test_live_monitor_lists_and_marks_a_streamed_runs_alerts(services, page):
    import httpx

    from exampc.client import LiveRun
    from exampc.ingest import read_log

    seeded, url, _ = services
    log = read_log(seeded.files["baseline"])
    schema = httpx.get(f"{seeded.api_url}/datasets/{seeded.datasets['baseline']}").json()
    declaration = {
        "name": "AVP streamed",
        "features": schema["feature_names"],
        "kpis": schema["kpi_names"],
        "variables": schema["variables"],
        "layout": schema["layout"],
        "extra": schema["extra_names"],
    }
    base = seeded.api_url.removesuffix("/api/v1")
    monitor = seeded.models["monitor"]
    run = LiveRun(base, TOKEN, declaration, monitor_id=monitor, budget=1e-6)
    rows = log.to_frame().drop(columns=["run"]).iloc[:5].to_dict("records")
    try:
        answers = [run.send_rows([row]) for row in rows]
        raised = [a for answer in answers for a in answer["alerts"]]
        assert {a["kind"] for a in raised} >= {"deadline"}  # a budget of 1 us: every solve late
        page.get(f"{url}/live?dataset={run.dataset['id']}")
        listed = wait_for(page, lambda d: text_of(d, "#lm-alert-list"), "the list of alerts")
        assert f"Alerts ({len(raised)})" in listed and "over its budget" in listed
        marked = graph_with(page, "lm-solve-time", "alert", 1)["alert"]
        on_solve_time = [
            a
            for a in raised
            if a["kind"] in ("deadline", "out_of_domain") or "solve_time" in a["detail"]
        ]
        assert marked == len(on_solve_time)
        shot(page, "live-monitor-alerts")
    finally:
        run.finish()
