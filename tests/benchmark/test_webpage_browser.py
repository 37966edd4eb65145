"""The leaderboard page in a real headless Chromium, opened from disk: sorting reorders the
rows, the set and horizon tabs (mouse and keyboard) show the records' values, the detail
row and the baseline's verdicts appear, a screenshot is taken, and nothing is requested.

The browser is Debian's ``chromium`` driven by Playwright (never a downloaded one). Without
it the test is skipped with the reason; with PEDBENCH_REQUIRE_BROWSER=1 (``.ci/run`` sets
it) a missing browser fails, so CI cannot pass by skipping.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from benchmark import leaderboard, webpage
from benchmark.compare import compare
from tests.benchmark.test_leaderboard import paper_like_records
from tests.records import groups_of

BROWSERS = ("chromium", "chromium-browser")


def _chromium() -> str:
    """The system Chromium's path; skips (fails under PEDBENCH_REQUIRE_BROWSER=1) without
    it or without Playwright."""
    problem = None
    executable = next((found for name in BROWSERS if (found := shutil.which(name))), None)
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        problem = "Playwright is not installed: pip install -e '.[test]'"
    if executable is None:
        problem = "no Chromium on PATH: apt-get install chromium"
    if problem is not None:
        if os.environ.get("PEDBENCH_REQUIRE_BROWSER") == "1":
            pytest.fail(f"PEDBENCH_REQUIRE_BROWSER=1 but {problem}")
        pytest.skip(problem)
    return executable


@pytest.fixture(scope="module")
def page_file(tmp_path_factory) -> tuple[Path, dict]:
    """The page of the paper-like records (two unimodal, three multimodal predictors), with
    its figures, and the run groups by name."""
    groups = groups_of(paper_like_records())
    out = tmp_path_factory.mktemp("site")
    webpage.write_site(groups, out)
    return out / "synthetic.html", {g.name: g for g in groups["synthetic"]}


@pytest.fixture(scope="module")
def browser():
    executable = _chromium()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as driver:
        # --no-sandbox: CI runs as root, where Chromium's sandbox refuses to start.
        launched = driver.chromium.launch(executable_path=executable, args=["--no-sandbox"])
        yield launched
        launched.close()


def _rows(page, metric: str) -> list[str]:
    return page.eval_on_selector_all(
        f'tbody[data-metric="{metric}"] tr.row', "rows => rows.map(r => r.dataset.predictor)")


def _shown(page, metric: str) -> dict[str, list[str]]:
    """Predictor -> texts of the visible value cells of ``metric``'s block."""
    return page.eval_on_selector_all(
        f'tbody[data-metric="{metric}"] tr.row',
        """rows => Object.fromEntries(rows.map(r => [r.dataset.predictor,
             Array.from(r.querySelectorAll("td[data-col]")).filter(td => td.offsetParent)
                  .map(td => td.querySelector(".val").textContent)]))""")


def test_the_page_sorts_switches_sets_and_horizons_and_fetches_nothing(browser, page_file,
                                                                       tmp_path):
    path, groups = page_file
    page = browser.new_page(viewport={"width": 1400, "height": 900})
    requests, errors = [], []
    page.on("request", lambda request: requests.append(request.url))
    page.on("pageerror", lambda error: errors.append(str(error)))
    page.goto(path.as_uri())
    assert page.title() == "pedbench leaderboard: synthetic"

    # Sorting: predRMS Full 1 s is dipa 0.181, app_net 0.179, app_pose 0.19.
    assert _rows(page, "predRMS") == ["app_net", "app_pose", "dipa"]
    page.click('thead button[data-sort="0"]')
    assert _rows(page, "predRMS") == ["app_net", "dipa", "app_pose"]
    assert page.get_attribute('thead th[data-col="0"]', "aria-sort") == "ascending"
    assert _rows(page, "RMS") == ["cv", "da"]
    page.click('thead button[data-sort="0"]')
    assert _rows(page, "predRMS") == ["app_pose", "dipa", "app_net"]
    assert page.get_attribute('thead th[data-col="0"]', "aria-sort") == "descending"
    # Each detail row moved with its row.
    assert page.eval_on_selector_all(
        'tbody[data-metric="predRMS"] tr', "rows => rows.map(r => r.className)") == \
        ["block"] + ["row", "detail"] * 3

    # Tabs: Motion changes (a click), then 3 s (the keyboard: End on the horizon tabs).
    page.click('[role="tab"][data-set="motion_changes"]')
    page.focus('[role="tab"][data-horizon=""]')
    page.keyboard.press("End")
    assert page.get_attribute('[role="tab"][data-horizon="3.0"]', "aria-selected") == "true"
    assert page.evaluate("document.activeElement.dataset.horizon") == "3.0"
    for metric in ("RMS", "predRMS", "NLL"):
        expected = {name: [leaderboard.shown(g.record.value("motion_changes", metric, "3.0"),
                                             metric)]
                    for name, g in groups.items() if metric in g.record.full.metrics}
        assert _shown(page, metric) == expected
    page.keyboard.press("ArrowLeft")
    assert _shown(page, "RMS") == {
        name: [leaderboard.shown(groups[name].record.value("motion_changes", "RMS", "2.0"),
                                 "RMS")] for name in ("cv", "da")}

    # The detail row opens from the keyboard and holds the interval, seeds and pedestrians.
    page.focus('tbody[data-metric="predRMS"] tr[data-predictor="dipa"] button.more')
    page.keyboard.press("Enter")
    detail = page.locator('tbody[data-metric="predRMS"] tr.detail:not([hidden])')
    assert detail.count() == 1
    text = detail.inner_text()
    assert "predRMS, Motion changes 2 s" in text and "95 % interval" in text
    assert "1 seed" in text and "Full 1 s" not in text

    # Verdicts against a chosen baseline are compare's, in words.
    page.select_option("#baseline", "app_net")
    (found,) = [d for d in compare(groups["dipa"], groups["app_net"])
                if (d.subset, d.metric, d.horizon) == ("full", "predRMS", "1.0")]
    page.click('[role="tab"][data-set=""]')
    page.click('[role="tab"][data-horizon=""]')
    verdict = page.inner_text('tbody[data-metric="predRMS"] tr[data-predictor="dipa"] '
                              'td[data-col="0"] .verdict')
    assert verdict.endswith(webpage.OUTCOMES[found.outcome])
    assert page.inner_text('tbody[data-metric="predRMS"] tr[data-predictor="app_net"] '
                           'td[data-col="0"] .verdict').endswith("baseline")
    assert "against app_net: " in detail.inner_text()

    shot = tmp_path / "leaderboard.png"
    page.screenshot(path=str(shot), full_page=True)
    assert shot.stat().st_size > 10_000
    assert errors == []
    assert [url for url in requests if not url.startswith(("file://", "data:"))] == []
    assert requests[0] == path.as_uri()
    page.close()


@pytest.mark.parametrize(("required", "outcome"), [("1", pytest.fail.Exception),
                                                   ("", pytest.skip.Exception)])
def test_a_missing_browser_fails_where_one_is_required_and_skips_elsewhere(
        monkeypatch, required, outcome):
    monkeypatch.setattr(shutil, "which", lambda name: None)
    monkeypatch.setenv("PEDBENCH_REQUIRE_BROWSER", required)
    with pytest.raises(outcome, match="apt-get install chromium"):
        _chromium()
