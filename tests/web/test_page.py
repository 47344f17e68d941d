"""The web page at ``/`` in headless Chromium against the live services.

The browser tests drive Debian's ``chromium`` through ``chromium-driver`` (Selenium) against the
real API, Celery worker and Redis on loopback (the e2e fixtures), with WebGL on SwiftShader so
the 3D view renders without a GPU.  Screenshots go to ``out/test-artifacts/web/``; with
``MARSPRINT_UPDATE_SCREENSHOT=1`` the finished-model screenshot also replaces
``docs/screenshot.png`` (the README's).  The static checks of the page are ``test_page_static.py``.
"""

from __future__ import annotations

import base64
import io
import os
import shutil
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from PIL import Image
from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By
from selenium.webdriver.common.keys import Keys

from shared.schemas import (
    STUDY_CALIBRATION,
    Calibration,
    JobOptions,
)
from tests.web.test_page_static import NUMBER_FIELDS, option_bounds

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = ROOT / "out" / "test-artifacts" / "web"
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"

#: The colours export.py writes into printable.obj (observed ochre, inferred blue-grey).
OBSERVED_RGB = (193, 104, 62)
INFERRED_RGB = (112, 128, 150)
#: app.js's scene background (0x15181e).
VIEWER_BACKGROUND = (0x15, 0x18, 0x1E)


# --- headless Chromium against the live services --------------------------------------------


@pytest.fixture(scope="module")
def live_api(stack: Any) -> str:
    """Base URL of the API (with the page) backed by Redis and one Celery worker."""
    return str(stack.base_url)


@pytest.fixture(scope="module")
def downloads(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("downloads")


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory, downloads: Path) -> Iterator[Any]:

    for exe in (CHROMIUM, CHROMEDRIVER):
        assert Path(exe).is_file(), f"{exe} is missing: scripts/setup.sh installs chromium and chromium-driver"
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in (
        "--headless=new",
        "--no-sandbox",  # the tests run as root
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-dev-shm-usage",
        # WebGL without a GPU: ANGLE on SwiftShader.
        "--use-gl=angle",
        "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader",
        "--window-size=1400,1000",
        f"--user-data-dir={tmp_path_factory.mktemp('chromium-profile')}",
    ):
        options.add_argument(flag)
    options.add_experimental_option(
        "prefs", {"download.default_directory": str(downloads), "download.prompt_for_download": False}
    )
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    # An explicit driver path: Selenium Manager never tries to download one.
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    driver.execute_cdp_cmd("Browser.setDownloadBehavior", {"behavior": "allow", "downloadPath": str(downloads)})
    try:
        yield driver
    finally:
        driver.quit()


def _wait(what: str, predicate: Callable[[], Any], timeout: float = 60.0, interval: float = 0.2) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(interval)


def _open(browser: Any, base_url: str, fragment: str = "") -> None:
    browser.get(f"{base_url}/{fragment}")
    _wait("the page script", lambda: browser.execute_script("return document.documentElement.dataset.ready"))


def _data(browser: Any, element_id: str, key: str) -> str | None:
    """``element.dataset[key]`` of one element (the page's state markers)."""
    value = browser.execute_script(f"return document.getElementById('{element_id}').dataset.{key} ?? null")
    return None if value is None else str(value)


def _job_id(browser: Any) -> str:
    """Full id of the job the page shows ('' before one is open)."""
    return str(browser.execute_script("return document.getElementById('job-id').title"))


def _text(browser: Any, element_id: str) -> str:
    return str(browser.execute_script(f"return document.getElementById('{element_id}').textContent")).strip()


def _visible(browser: Any, element_id: str) -> bool:
    return bool(browser.execute_script(f"return !document.getElementById('{element_id}').closest('[hidden]')"))


def _canvas_rgb(browser: Any) -> np.ndarray:
    """(H, W, 3) uint8 pixels of the viewer canvas (it keeps its drawing buffer)."""
    url = browser.execute_script("return document.getElementById('viewer').toDataURL('image/png')")
    data = base64.b64decode(url.split(",", 1)[1])
    rgb: np.ndarray = np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))
    return rgb


def _model_mask(rgb: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels that differ from the viewer's background colour."""
    mask: np.ndarray = np.abs(rgb.astype(np.int64) - np.asarray(VIEWER_BACKGROUND)).sum(axis=2) > 24
    return mask


def _near(rgb: np.ndarray, colour: tuple[int, int, int]) -> float:
    """Fraction of model pixels whose chromaticity matches ``colour`` (shading scales brightness only)."""
    px = rgb[_model_mask(rgb)].astype(np.float64)
    chroma = px / np.maximum(px.sum(axis=1, keepdims=True), 1.0)
    ref = np.asarray(colour, dtype=np.float64) / sum(colour)
    return float((np.abs(chroma - ref).max(axis=1) < 0.03).mean()) if len(px) else 0.0


def _save_screenshot(browser: Any, name: str) -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    height = int(browser.execute_script("return document.documentElement.scrollHeight"))
    width = int(browser.execute_script("return window.outerWidth"))
    browser.set_window_size(width, height + 120)
    browser.execute_script("window.scrollTo(0, 0)")
    time.sleep(0.3)  # one frame for the resized canvas
    path = ARTIFACTS / name
    browser.save_screenshot(str(path))
    return path


def _jobs_total(base_url: str) -> int:
    return int(httpx.get(f"{base_url}/v1/jobs", params={"limit": 1}).json()["total"])


def _submit(browser: Any, base_url: str, left: Path, right: Path, calibration: Path | None = None) -> None:
    """Open the page, choose the files and submit from the keyboard (focus the button, Enter)."""

    _open(browser, base_url)
    browser.find_element(By.ID, "left").send_keys(str(left))
    browser.find_element(By.ID, "right").send_keys(str(right))
    if calibration is not None:
        browser.find_element(By.ID, "calibration").send_keys(str(calibration))
    submit = browser.find_element(By.ID, "submit")
    browser.execute_script("arguments[0].focus()", submit)
    submit.send_keys(Keys.ENTER)


def _mismatched_pair(directory: Path, ext: str) -> tuple[Path, Path]:
    """Random-texture images of 64×48 (left) and 64×40 (right) pixels."""
    rng = np.random.default_rng(0)
    paths = (directory / f"left.{ext}", directory / f"right.{ext}")
    for path, rows in zip(paths, (48, 40), strict=True):
        Image.fromarray(rng.integers(0, 255, (rows, 64), dtype=np.uint8)).save(path)
    return paths


@pytest.fixture(scope="module")
def demo_pair(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from services.worker.pipeline import synth

    # The demo scene rendered at half the study's size: the same terrain, a job of a few seconds.
    scene = synth.make_scene(0, calib=STUDY_CALIBRATION.rescaled(320, 240))
    return synth.write_scene(scene, tmp_path_factory.mktemp("demo-scene"))


@pytest.mark.e2e
@pytest.mark.slow
def test_demo_pair_from_upload_to_watertight_stl(
    browser: Any, live_api: str, demo_pair: dict[str, Path], downloads: Path
) -> None:
    browser.get_log("browser")  # start this test's console log afresh
    _submit(browser, live_api, demo_pair["left"], demo_pair["right"], demo_pair["calib"])

    job_id = _wait("the job panel", lambda: _job_id(browser))
    percents = []

    def finished() -> bool:
        # The status first: once it reads final, the bar read after it shows the final update too
        # (the page sets both in one handler); read the other way round, a job finishing between
        # the two reads would leave its last percent unseen.
        done = _data(browser, "job", "status") in ("succeeded", "failed", "cancelled")
        percents.append(int(browser.execute_script("return document.getElementById('progress').value")))
        return done

    _wait("the job to finish", finished, timeout=600)
    assert _data(browser, "job", "status") == "succeeded", _text(browser, "job-error")
    assert percents[-1] == 100 and percents == sorted(percents), percents
    assert "100 %" in _text(browser, "percent")
    assert browser.find_element(By.ID, "progress-label").get_attribute("aria-live") == "polite"

    _wait("the 3D view", lambda: _data(browser, "viewer", "state") not in (None, "loading"), timeout=120)
    state = _data(browser, "viewer", "state")
    assert state == "ready", _text(browser, "viewer-status")
    rgb = _canvas_rgb(browser)
    assert rgb.shape[0] > 100 and rgb.shape[1] > 100
    model = _model_mask(rgb)
    assert 0.05 < model.mean() < 0.95, f"model covers {model.mean():.3f} of the canvas"
    assert rgb[model].std() > 10, "the model is drawn in one flat colour"
    observed, inferred = _near(rgb, OBSERVED_RGB), _near(rgb, INFERRED_RGB)
    assert observed > 0.01 and inferred > 0.01, (observed, inferred)

    metrics = httpx.get(f"{live_api}/v1/jobs/{job_id}/metrics").json()["printable"]
    assert _text(browser, "m-watertight") == "yes" and metrics["watertight"] is True
    assert _text(browser, "m-size") == " × ".join(f"{v:.1f}" for v in metrics["bbox_mm"]) + " mm"
    assert _text(browser, "m-inferred") == f"{100 * metrics['inferred_fraction']:.1f} %"

    shot = _save_screenshot(browser, "finished-model.png")
    if os.environ.get("MARSPRINT_UPDATE_SCREENSHOT") == "1":
        shutil.copyfile(shot, ROOT / "docs" / "screenshot.png")
    browser.set_window_size(1400, 1000)

    # Uniform colour from the keyboard: the blue-grey of inferred regions disappears.
    toggle = browser.find_element(By.ID, "colour-toggle")
    browser.execute_script("arguments[0].focus()", toggle)
    toggle.send_keys(Keys.SPACE)
    assert not toggle.is_selected()
    uniform = _canvas_rgb(browser)
    assert _near(uniform, INFERRED_RGB) < inferred / 5
    toggle.send_keys(Keys.SPACE)

    # Arrow keys on the focused canvas turn the model.
    before = _canvas_rgb(browser)
    canvas = browser.find_element(By.ID, "viewer")
    browser.execute_script("arguments[0].focus()", canvas)
    canvas.send_keys(Keys.ARROW_LEFT * 6)
    assert np.abs(_canvas_rgb(browser).astype(int) - before.astype(int)).mean() > 2

    # Download the STL through its link and check it is a watertight solid.
    link = browser.find_element(By.CSS_SELECTOR, 'a[data-artifact="printable.stl"]')
    link.click()
    stl = downloads / "printable.stl"
    _wait("the STL download", lambda: stl.is_file() and not list(downloads.glob("*.crdownload")), timeout=60)
    import trimesh

    mesh = trimesh.load_mesh(stl, file_type="stl")
    assert mesh.is_watertight and mesh.volume > 0
    assert np.allclose(mesh.extents, metrics["bbox_mm"], rtol=1e-3)
    for name in ("printable.obj", "printable.3mf", "metrics.json"):
        assert browser.find_elements(By.CSS_SELECTOR, f'a[data-artifact="{name}"]'), name
    for img in ("img-preview", "img-disparity"):
        assert browser.execute_script(f"return document.getElementById('{img}').naturalWidth") > 0, img

    severe = [entry["message"] for entry in browser.get_log("browser") if entry["level"] == "SEVERE"]
    assert not severe, severe

    # The recent-jobs list reopens the job after a reload; the page fits a phone's width.
    _open(browser, live_api)
    button = _wait(
        "the job in the recent list", lambda: browser.find_elements(By.CSS_SELECTOR, f'button[data-job-id="{job_id}"]')
    )[0]
    browser.execute_script("arguments[0].focus()", button)
    button.send_keys(Keys.ENTER)
    _wait("the reopened 3D view", lambda: _data(browser, "viewer", "state") == "ready")
    # A phone's viewport (window sizes have a floor in headless Chromium; emulation does not).
    browser.execute_cdp_cmd(
        "Emulation.setDeviceMetricsOverride", {"width": 390, "height": 844, "deviceScaleFactor": 1, "mobile": True}
    )
    try:
        overflow = browser.execute_script("return document.documentElement.scrollWidth - window.innerWidth")
        assert overflow <= 0, f"the page is {overflow} px wider than a 390 px screen"
        canvas_width = browser.execute_script("return document.getElementById('viewer').clientWidth")
        assert 300 <= canvas_width <= 390
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        browser.save_screenshot(str(ARTIFACTS / "narrow.png"))
    finally:
        browser.execute_cdp_cmd("Emulation.clearDeviceMetricsOverride", {})


@pytest.mark.e2e
def test_mismatched_pngs_are_stopped_before_upload(browser: Any, live_api: str, tmp_path: Path) -> None:
    before = _jobs_total(live_api)
    _submit(browser, live_api, *_mismatched_pair(tmp_path, "png"))
    message = _wait("the right image's message", lambda: _text(browser, "right-error"))
    assert "64×40" in message and "64×48" in message
    assert browser.find_element(By.ID, "right").get_attribute("aria-invalid") == "true"
    assert not _visible(browser, "form-error")
    assert _jobs_total(live_api) == before


@pytest.mark.e2e
def test_api_refusal_is_shown_next_to_the_form(browser: Any, live_api: str, tmp_path: Path) -> None:
    # Browsers cannot decode TIFF, so the page leaves the size check to the API.
    before = _jobs_total(live_api)
    _submit(browser, live_api, *_mismatched_pair(tmp_path, "tif"))
    _wait("the API's error", lambda: _visible(browser, "form-error"))
    text = _text(browser, "form-error")
    assert "HTTP 422" in text and "image_size_mismatch" in text and "64x48" in text and "64x40" in text
    assert browser.find_element(By.ID, "form-error").get_attribute("role") == "alert"
    assert "64x40" in _text(browser, "right-error")
    assert _jobs_total(live_api) == before


@pytest.mark.e2e
def test_failed_job_shows_its_code_and_detail(browser: Any, live_api: str, tmp_path: Path) -> None:
    # A featureless pair passes every upload check; the worker then fails it (no texture).
    flat = tmp_path / "flat.png"
    Image.fromarray(np.full((120, 160), 128, dtype=np.uint8)).save(flat)
    _submit(browser, live_api, flat, flat)
    _wait("the job to fail", lambda: _data(browser, "job", "status") == "failed", timeout=120)
    job_id = _job_id(browser)
    error = httpx.get(f"{live_api}/v1/jobs/{job_id}").json()["error"]
    text = _text(browser, "job-error")
    assert error["code"] in text and error["detail"] in text
    assert not _visible(browser, "result")


@pytest.mark.e2e
def test_rover_request_is_sent_as_json(browser: Any, live_api: str) -> None:
    from selenium.webdriver.support.ui import Select

    _open(browser, live_api)
    browser.find_element(By.CSS_SELECTOR, 'input[name="source"][value="rover"]').click()
    assert not _visible(browser, "upload-fields") and _visible(browser, "rover-fields")
    Select(browser.find_element(By.ID, "mission")).select_by_value("m2020")
    Select(browser.find_element(By.ID, "camera")).select_by_value("hazcam_front")
    browser.find_element(By.ID, "sol").send_keys("120")
    browser.find_element(By.ID, "sclk").send_keys("12ab")
    browser.find_element(By.ID, "submit").click()
    assert "Digits" in _wait("the clock's message", lambda: _text(browser, "sclk-error"))

    sclk = browser.find_element(By.ID, "sclk")
    sclk.clear()
    sclk.send_keys("0398373245.5")
    size = browser.find_element(By.ID, "print_size_mm")
    size.clear()
    size.send_keys("80")
    browser.find_element(By.ID, "submit").click()
    # The test services point the NASA source at a closed loopback port: the job fails there.
    _wait("the rover job to fail", lambda: _data(browser, "job", "status") == "failed", timeout=120)
    job = httpx.get(f"{live_api}/v1/jobs/{_job_id(browser)}").json()
    assert job["kind"] == "rover"
    assert job["source"] == {"mission": "m2020", "sol": 120, "sclk": "0398373245.5", "camera": "hazcam_front"}
    assert job["options"]["print_size_mm"] == 80.0
    assert job["error"]["code"] in _text(browser, "job-error")


#: Wraps fetch() before the page's scripts run so /v1/limits describes a stricter deployment.
_STRICTER_LIMITS = """
const realFetch = window.fetch;
window.fetch = async (input, init) => {
  const res = await realFetch(input, init);
  if (!String(input).endsWith('/v1/limits')) return res;
  const body = await res.json();
  body.upload.max_upload_bytes = 1000;
  body.options.print_size_mm.maximum = 500;
  body.options.print_size_mm.default = 90;
  return new Response(JSON.stringify(body), { status: 200, headers: { 'Content-Type': 'application/json' } });
};
"""


@pytest.mark.e2e
def test_the_form_takes_its_limits_from_the_api(browser: Any, live_api: str, tmp_path: Path) -> None:
    from selenium.webdriver.support.ui import Select

    _open(browser, live_api)
    defaults = JobOptions()
    for field in NUMBER_FIELDS:
        el = browser.find_element(By.ID, field)
        assert (float(el.get_attribute("min")), float(el.get_attribute("max"))) == option_bounds(field)
        assert float(el.get_attribute("value")) == getattr(defaults, field)
    for select in ("stereo", "completion", "print_mode"):
        chosen = Select(browser.find_element(By.ID, select)).first_selected_option.get_attribute("value")
        assert chosen == getattr(defaults, select).value
    checked = browser.find_elements(By.CSS_SELECTOR, 'input[name="formats"]:checked')
    assert sorted(b.get_attribute("value") for b in checked) == sorted(f.value for f in defaults.formats)
    required = [name for name, f in Calibration.model_fields.items() if f.is_required()]
    assert _text(browser, "calibration-keys") == ", ".join(required)
    assert "50.0 MiB" in _text(browser, "left-hint") and "16 megapixels" in _text(browser, "left-hint")

    # A deployment with other limits: the page follows what the API says, copying nothing.
    ident = browser.execute_cdp_cmd("Page.addScriptToEvaluateOnNewDocument", {"source": _STRICTER_LIMITS})
    try:
        before = _jobs_total(live_api)
        _submit(browser, live_api, *_mismatched_pair(tmp_path, "png"))
        message = _wait("the left image's message", lambda: _text(browser, "left-error"))
        assert "the limit is 1000 B" in message, message
        size = browser.find_element(By.ID, "print_size_mm")
        assert size.get_attribute("max") == "500" and size.get_attribute("value") == "90"
        assert "1000 B" in _text(browser, "left-hint")
        assert _jobs_total(live_api) == before
    finally:
        browser.execute_cdp_cmd("Page.removeScriptToEvaluateOnNewDocument", {"identifier": ident["identifier"]})
