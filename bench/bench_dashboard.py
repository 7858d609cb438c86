"""Dashboard benchmark: time from navigation to every graph of a page drawn with data.

Run against a dashboard on a seeded store, e.g. one started by
`python tests/fixtures_dashboard.py /tmp/dash-seed` (it prints the dashboard URL):

    python bench/bench_dashboard.py http://127.0.0.1:PORT [--repeat 5]

Headless Debian Chromium loads each page `repeat` times; prints the median and
the largest wall time (s) until all the page's graphs hold data and its content is
shown (the overview's tables, the upload field). Goal: well under 1 s.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

# page -> graphs that must hold data; the live monitor is timed to its first draw
PAGES = {
    "/": (),
    "/live": ("lm-cost", "lm-solve-time"),
    "/approx": ("ap-plans", "ap-compare"),
    "/explanations": (
        "ex-left-beeswarm",
        "ex-right-beeswarm",
        "ex-left-dependence",
        "ex-right-dependence",
    ),
    "/formulas": ("fo-pareto", "fo-region"),
    "/upload": (),
}
# page -> an element that holds the page's content once shown (pages without graphs: the
# app's shell alone is there before the page's first callback answers)
CONTENT = {"/": "#ov-datasets table, #ov-datasets .message", "/upload": "#up-file"}
READY = """
const ids = arguments[0], content = arguments[1];
if (!document.querySelector('#_pages_content')) return false;
if (document.querySelector('._dash-loading, [data-dash-is-loading="true"]')) return false;
if (content && !document.querySelector(content)) return false;
return ids.every(id => {
  const el = document.querySelector(`#${id} .js-plotly-plot`);
  return el && el._fullData && el._fullData.some(t => (t.x || t.y || []).length > 0);
});
"""


def browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = "/usr/bin/chromium"
    profile = tempfile.mkdtemp(prefix="bench-chromium-")
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu",
                "--disable-background-networking", "--window-size=1500,1100",
                f"--user-data-dir={profile}"):  # fmt: skip
        options.add_argument(arg)
    return webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=options)


def load_time(
    driver, url: str, graphs: tuple[str, ...], content: str | None = None, timeout: float = 30.0
) -> float:
    start = time.perf_counter()
    driver.get(url)
    while time.perf_counter() - start < timeout:
        if driver.execute_script(READY, list(graphs), content):
            return time.perf_counter() - start
        time.sleep(0.01)
    raise TimeoutError(f"{url} did not draw {graphs or content} within {timeout} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("url", help="the dashboard, e.g. http://127.0.0.1:8050")
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    driver = browser()
    try:
        load_time(driver, args.url + "/", ())  # warm the browser cache of Dash's scripts
        for path, graphs in PAGES.items():
            content = CONTENT.get(path)
            runs = [load_time(driver, args.url + path, graphs, content) for _ in range(args.repeat)]
            print(f"{path:14s} median {np.median(runs):.3f} s   max {max(runs):.3f} s")
    finally:
        driver.quit()


if __name__ == "__main__":
    main()
