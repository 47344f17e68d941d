"""The page's multi-pair requests in headless Chromium against the live services (see test_page.py).

Two synthetic Navcam pairs with their camera models are uploaded from the pair rows, the job
shows each pair's progress, and the finished fused print can be coloured by its uncertainty;
the rover form sends several clocks, and "every pair at the rover's position", as JSON.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
import pytest
from selenium.webdriver.common.by import By
from selenium.webdriver.support.ui import Select

from tests.utils.navcam import navcam_pairs
from tests.web import test_page as page
from tests.web.test_page import _data, _job_id, _open, _save_screenshot, _text, _visible, _wait

# The browser and the live services of test_page.py (module fixtures, found by name).
browser, downloads, live_api = page.browser, page.downloads, page.live_api

pytestmark = [pytest.mark.e2e, pytest.mark.slow]


@pytest.fixture(scope="module")
def stack_env() -> dict[str, str]:
    return {"MARSPRINT_JOB_TIME_LIMIT_S": "120", "MARSPRINT_VISIBILITY_TIMEOUT_S": "150"}


def _pair_files(directory: Path) -> list[dict[str, Path]]:
    rows = []
    for k, (left, right, left_model, right_model) in enumerate(navcam_pairs()):
        files = {"left": left, "right": right, "left_model": left_model, "right_model": right_model}
        paths = {}
        for field, data in files.items():
            path = directory / f"pair{k}_{field}.{'json' if 'model' in field else 'png'}"
            path.write_bytes(data)
            paths[field] = path
        rows.append(paths)
    return rows


def test_two_pairs_from_the_pair_rows_to_a_fused_print_with_sigma_colours(
    browser: Any, live_api: str, tmp_path: Path
) -> None:
    _open(browser, live_api)
    browser.find_element(By.CSS_SELECTOR, 'input[name="source"][value="pairs"]').click()
    assert _visible(browser, "pairs-fields") and not _visible(browser, "upload-fields")
    assert len(browser.find_elements(By.CSS_SELECTOR, "#pair-rows .pair-row")) == 2
    browser.find_element(By.ID, "submit").click()
    assert "Pair 1 needs" in _wait("the missing files' message", lambda: _text(browser, "pairs-error"))
    for k, row in enumerate(_pair_files(tmp_path)):
        for field, path in row.items():
            browser.find_element(By.ID, f"pair{k}-{field}").send_keys(str(path))
    browser.find_element(By.ID, "submit").click()
    _wait("per-pair progress", lambda: len(browser.find_elements(By.CSS_SELECTOR, "#pair-progress li")) == 2, 120)
    # In one script: the page rebuilds these rows at every poll, so elements found in one call
    # can be stale by the next.
    labels = browser.execute_script(
        "return [...document.querySelectorAll('#pair-progress li')].map((li) => li.textContent)"
    )
    assert all("upload pair" in label for label in labels), labels
    _wait("the fused job", lambda: _data(browser, "job", "status") == "succeeded", timeout=300)
    job = httpx.get(f"{live_api}/v1/jobs/{_job_id(browser)}").json()
    assert [p["status"] for p in job["pairs"]] == ["succeeded", "succeeded"]
    _wait("the model", lambda: _data(browser, "viewer", "state") == "ready", timeout=60)
    assert _visible(browser, "sigma-choice")
    browser.find_element(By.ID, "sigma-toggle").click()
    legend = _wait("the sigma legend", lambda: _visible(browser, "sigma-legend") and _text(browser, "sigma-legend"))
    assert "sigma" in legend or "σ" in legend
    _save_screenshot(browser, "fused-sigma.png")
    names = set(
        browser.execute_script("return [...document.querySelectorAll('#downloads a')].map((a) => a.dataset.artifact)")
    )
    assert {"printable.stl", "dem.tif"} <= names


def test_rover_clocks_and_every_pair_at_a_position_are_sent_as_json(browser: Any, live_api: str) -> None:
    _open(browser, live_api)
    browser.find_element(By.CSS_SELECTOR, 'input[name="source"][value="rover"]').click()
    Select(browser.find_element(By.ID, "mission")).select_by_value("m2020")
    browser.find_element(By.ID, "sol").send_keys("395")
    Select(browser.find_element(By.ID, "rover-pairs")).select_by_value("several")
    assert _visible(browser, "sclks-field") and not _visible(browser, "sclk-field")
    browser.find_element(By.ID, "sclks").send_keys("702014201")
    browser.find_element(By.ID, "submit").click()
    assert "two clocks" in _wait("the clocks' message", lambda: _text(browser, "sclks-error"))
    browser.find_element(By.ID, "sclks").send_keys(", 702014384")
    browser.find_element(By.ID, "submit").click()
    # The test services point the NASA source at a closed loopback port: the pairs fail there.
    _wait("the rover job to fail", lambda: _data(browser, "job", "status") == "failed", timeout=120)
    job = httpx.get(f"{live_api}/v1/jobs/{_job_id(browser)}").json()
    assert job["source"]["sclks"] == ["702014201", "702014384"] and len(job["pairs"]) == 2
    assert len(browser.find_elements(By.CSS_SELECTOR, "#pair-progress li.failed")) == 2

    Select(browser.find_element(By.ID, "rover-pairs")).select_by_value("all")
    assert _visible(browser, "sclk-field")
    browser.find_element(By.ID, "submit").click()
    _wait("the second job", lambda: _job_id(browser) != job["id"], timeout=30)
    second = httpx.get(f"{live_api}/v1/jobs/{_job_id(browser)}").json()
    assert second["source"]["all_at_position"] is True and second["source"]["sclk"] is None
