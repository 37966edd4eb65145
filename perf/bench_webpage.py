"""Size and first render of the leaderboard page of the default dataset in headless Chromium.

Builds the page of one dataset from the committed records (timed too: the value matrix, the
verdicts of every ordered pair and the figures), then opens it from disk in Debian's
Chromium through Playwright several times and reports the best and median of the
Performance API's first contentful paint and load event, measured from navigation start.
Budgets (issue 26): the page ≤ 2 MB, first render ≤ 1 s.

    python perf/bench_webpage.py [--records leaderboard/records] [--dataset synthetic]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmark import webpage  # noqa: E402
from benchmark.compare import load_groups  # noqa: E402

SIZE_BUDGET = 2 * 2**20
RENDER_BUDGET_S = 1.0
#: Milliseconds from navigation start to the first contentful paint and to the load event.
TIMING = """() => {
  const nav = performance.getEntriesByType("navigation")[0];
  const paint = performance.getEntriesByName("first-contentful-paint")[0];
  return {fcp: paint ? paint.startTime : null, load: nav.loadEventEnd};
}"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--records", type=Path, default=Path("leaderboard/records"))
    parser.add_argument("--dataset", default="synthetic")
    parser.add_argument("--loads", type=int, default=7)
    args = parser.parse_args()
    executable = shutil.which("chromium") or shutil.which("chromium-browser")
    if executable is None:
        sys.exit("bench_webpage.py: no Chromium on PATH; apt-get install chromium")
    from playwright.sync_api import sync_playwright

    groups = load_groups(args.records, args.dataset)
    began = time.perf_counter()
    pages = webpage.site(groups, datasets=[args.dataset])
    build_s = time.perf_counter() - began
    page_bytes = pages[webpage.page_name(args.dataset)]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / webpage.page_name(args.dataset)
        path.write_bytes(page_bytes)
        fcp, load = [], []
        with sync_playwright() as driver:
            browser = driver.chromium.launch(executable_path=executable,
                                             args=["--no-sandbox"])
            for _ in range(args.loads):
                page = browser.new_page(viewport={"width": 1400, "height": 900})
                page.goto(path.as_uri(), wait_until="load")
                page.wait_for_function("performance.getEntriesByType('navigation')[0]"
                                       ".loadEventEnd > 0")
                found = page.evaluate(TIMING)
                fcp.append(found["fcp"] / 1000)
                load.append(found["load"] / 1000)
                page.close()
            browser.close()
    size = len(page_bytes)
    print(f"{args.dataset}: page {size / 2**20:.2f} MB ({size} bytes; budget "
          f"{SIZE_BUDGET / 2**20:.0f} MB), site built in {build_s:.1f} s")
    print(f"first contentful paint: best {min(fcp):.3f} s, median {statistics.median(fcp):.3f} s;"
          f" load event: best {min(load):.3f} s, median {statistics.median(load):.3f} s "
          f"(budget {RENDER_BUDGET_S:.0f} s; {args.loads} loads, {executable})")


if __name__ == "__main__":
    main()
