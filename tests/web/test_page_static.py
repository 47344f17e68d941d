"""The web page at ``/`` without a browser: its form against JobOptions, its scripts, vendored three.js.

The form's fields, selects and checkboxes must be the job options' own (no copied bounds,
limits, stage names or calibration keys: the page reads those from ``GET /v1/limits``); every
module import must resolve to a vendored file.  The browser tests are ``test_page.py``.
"""

from __future__ import annotations

import json
import re
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import pytest

from shared.schemas import (
    JOB_STAGES,
    CompletionMethod,
    JobOptions,
    OutputFormat,
    PrintMode,
    RoverCamera,
    RoverMission,
    StereoMethod,
)

ROOT = Path(__file__).resolve().parents[2]
STATIC = ROOT / "services" / "api" / "static"


# --- the page's HTML and its vendored modules (no browser) ---------------------------------


class _Form(HTMLParser):
    """Collect inputs, selects (with options) and the import map of index.html."""

    def __init__(self) -> None:
        super().__init__()
        self.inputs: dict[str, dict[str, str | None]] = {}
        self.checkboxes: dict[str, list[dict[str, str | None]]] = {}
        self.selects: dict[str, list[dict[str, str | None]]] = {}
        self._select: str | None = None
        self._script_type: str | None = None
        self.importmap = ""
        self.labels_for: set[str] = set()

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if tag == "input" and a.get("type") in ("checkbox", "radio"):
            self.checkboxes.setdefault(a.get("name") or "", []).append(a)
        elif tag == "input" and a.get("id"):
            self.inputs[a["id"] or ""] = a
        elif tag == "select":
            self._select = a.get("id")
            self.selects[self._select or ""] = []
        elif tag == "option" and self._select is not None:
            self.selects[self._select].append(a)
        elif tag == "label" and a.get("for"):
            self.labels_for.add(a["for"] or "")
        elif tag == "script":
            self._script_type = a.get("type")

    def handle_endtag(self, tag: str) -> None:
        if tag == "select":
            self._select = None
        elif tag == "script":
            self._script_type = None

    def handle_data(self, data: str) -> None:
        if self._script_type == "importmap":
            self.importmap += data


@pytest.fixture(scope="module")
def page() -> _Form:
    parser = _Form()
    parser.feed((STATIC / "index.html").read_text(encoding="utf-8"))
    return parser


def option_bounds(field: str) -> tuple[float, float]:
    lo = hi = None
    for meta in JobOptions.model_fields[field].metadata:
        lo = getattr(meta, "ge", lo)
        hi = getattr(meta, "le", hi)
    assert lo is not None and hi is not None
    return float(lo), float(hi)


NUMBER_FIELDS = ["print_size_mm", "base_thickness_mm", "vertical_exaggeration"]


@pytest.mark.parametrize("field", NUMBER_FIELDS)
def test_number_fields_are_job_options_without_copied_bounds(page: _Form, field: str) -> None:
    # Bounds and defaults come from GET /v1/limits at load time (checked in the browser below).
    el = page.inputs[field]
    assert field in JobOptions.model_fields and field in page.labels_for
    assert el["type"] == "number" and not {"value", "min", "max"} & set(el)


@pytest.mark.parametrize(
    ("select", "enum"),
    [
        ("stereo", StereoMethod),
        ("completion", CompletionMethod),
        ("print_mode", PrintMode),
        ("mission", RoverMission),
        ("camera", RoverCamera),
    ],
)
def test_selects_label_every_enum_value(page: _Form, select: str, enum: Any) -> None:
    options = page.selects[select]
    assert sorted(o["value"] or "" for o in options) == sorted(m.value for m in enum)
    assert not [o for o in options if "selected" in o], "the default comes from /v1/limits"
    assert select in page.labels_for


def test_format_checkboxes_match_output_formats(page: _Form) -> None:
    boxes = page.checkboxes["formats"]
    assert sorted(b["value"] or "" for b in boxes) == sorted(f.value for f in OutputFormat)
    assert not [b for b in boxes if "checked" in b], "the default comes from /v1/limits"


def test_the_scripts_copy_no_limits_stages_or_calibration_keys() -> None:
    scripts = "\n".join(path.read_text(encoding="utf-8") for path in STATIC.glob("*.js"))
    assert "GET /v1/limits" in scripts or "/v1/limits" in scripts
    stage_list = ", ".join(f"'{s}'" for s in JOB_STAGES[:3])
    for copy in (stage_list, "'baseline_m', 'width'", "16_000_000", "50 * 1024", "64 * 1024"):
        assert copy not in scripts, copy
    html = (STATIC / "index.html").read_text(encoding="utf-8")
    assert "baseline_m" not in html and "50 MiB" not in html and 'accept="image' not in html


def test_vendored_three_matches_the_pin() -> None:
    pinned = json.loads((ROOT / "web" / "package.json").read_text())["dependencies"]["three"]
    lock = json.loads((ROOT / "web" / "package-lock.json").read_text())
    assert lock["packages"]["node_modules/three"]["version"] == pinned
    vendor = STATIC / "vendor" / "three"
    assert (vendor / "VERSION").read_text().strip() == pinned
    assert "MIT License" in (vendor / "LICENSE").read_text()
    revision = re.search(r"const REVISION = '(\d+)'", (vendor / "build" / "three.core.js").read_text())
    assert revision is not None and pinned == f"0.{revision.group(1)}.0"


def _resolve(specifier: str, imports: dict[str, str], base: Path) -> Path:
    if specifier in imports:
        return (STATIC / imports[specifier]).resolve()
    for prefix, target in imports.items():
        if prefix.endswith("/") and specifier.startswith(prefix):
            return (STATIC / target / specifier[len(prefix) :]).resolve()
    assert specifier.startswith("."), f"bare import {specifier!r} is not in the import map"
    return (base.parent / specifier).resolve()


def test_every_module_import_resolves_to_a_vendored_file(page: _Form) -> None:
    imports = json.loads(page.importmap)["imports"]
    pending, seen = [STATIC / "app.js"], set()
    while pending:
        module = pending.pop()
        if module in seen:
            continue
        seen.add(module)
        assert module.is_file(), f"{module} is imported but missing"
        assert STATIC.resolve() in module.parents or module == STATIC / "app.js"
        for specifier in re.findall(
            r"""(?m)^\s*(?:import|export)\b[^'"]*?from\s*['"]([^'"]+)['"]""", module.read_text()
        ):
            pending.append(_resolve(specifier, imports, module))
    # app.js and its modules (api, dom, form, pairs, job, viewer); three.module.js, three.core.js,
    # OBJLoader, STLLoader, OrbitControls
    assert {m.name for m in seen if m.parent == STATIC.resolve()} == {
        "app.js", "api.js", "dom.js", "form.js", "pairs.js", "job.js", "viewer.js"
    }
    assert len(seen) == 12


def test_page_is_served_at_root_without_shadowing_the_api() -> None:
    from fastapi.testclient import TestClient

    from services.api.app.main import create_app

    with TestClient(create_app()) as client:
        index = client.get("/")
        assert index.status_code == 200 and index.headers["content-type"].startswith("text/html")
        assert 'type="importmap"' in index.text
        module = client.get("/vendor/three/build/three.module.js")
        assert module.status_code == 200 and "javascript" in module.headers["content-type"]
        assert client.get("/healthz").json() == {"status": "ok"}
        missing = client.get("/v1/jobs/not-a-job-id")
        assert missing.status_code == 404 and missing.json()["code"] == "job_not_found"
