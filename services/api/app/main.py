"""The FastAPI application: ``create_app()`` wires settings, stores, queue, errors and routes.

Run it with ``python -m services.api`` (uvicorn, host and port from ``MARSPRINT_API_*``).  This
module imports no pipeline, numpy, torch or open3d code: the API stays light and enqueues work
by task name.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.utils import get_openapi
from fastapi.staticfiles import StaticFiles
from pydantic.json_schema import models_json_schema

from services.api.app.deps import JobQueue, Services
from services.api.app.errors import error_catalogue, install_error_handlers, renamed_codes
from services.api.app.routes import health, jobs, limits
from shared.config import Settings, get_settings
from shared.jobs import JobStore
from shared.schemas import ErrorResponse, JobCreate, JobUpload
from shared.storage import store_from_settings

API_VERSION = "1.1.0"
#: The web page and its vendored three.js modules, served at ``/``.
STATIC_DIR = Path(__file__).resolve().parent.parent / "static"
DESCRIPTION = """Turn a stereo image pair into a 3D-printable terrain model.

Submit a pair with `POST /v1/jobs` (multipart `left`, `right`, optional `calibration`, options as
fields) or name a rover pair with a JSON body; follow `GET /v1/jobs/{id}` or its `/events` stream;
download `printable.stl` / `.obj` / `.3mf`, `metrics.json` and previews from `/artifacts/{name}`.
`GET /v1/limits` says what this deployment accepts (byte and pixel limits, option bounds and
defaults, calibration keys, stage names).  Every error, and a failed job's `error`, is
`{"code": "...", "detail": "..."}` with a stable code; the `ErrorResponse` schema lists every code
under `x-error-codes`: its meaning, its old names, and the HTTP status a request meeting it gets
(codes such as `job_timeout` or `no_texture` usually appear as a failed job's `error`).

## Changelog

**1.1.0**: `GET /v1/limits` added.  The job's `error` and HTTP errors share the one
`ErrorResponse` schema (the `JobError` schema is gone; same fields).  Error codes renamed so each
names one situation (old → new):

"""


def create_app(settings: Settings | None = None, services: Services | None = None) -> FastAPI:
    """Build the API.

    Parameters
    ----------
    settings : Settings, optional
        Defaults to the process settings (``MARSPRINT_*`` environment).
    services : Services, optional
        Injected collaborators (tests); built from ``settings`` otherwise.  Nothing connects
        until the first request.
    """
    settings = settings or get_settings()
    if services is None:
        services = Services(
            settings=settings,
            jobs=JobStore.from_settings(settings),
            store=store_from_settings(settings),
            queue=JobQueue(settings),
        )
    app = FastAPI(
        title="marsprint",
        version=API_VERSION,
        description=DESCRIPTION + _renames_text(),
        separate_input_output_schemas=False,
        # Operation ids are the handler names: generated clients get create_job, read_job, ...
        generate_unique_id_function=lambda route: route.name,
        openapi_tags=[
            {"name": "jobs", "description": "Reconstruction jobs and their artifacts."},
            {"name": "limits", "description": "What this deployment accepts."},
            {"name": "health", "description": "Probes for orchestrators."},
        ],
    )
    app.state.services = services
    install_error_handlers(app)
    if settings.cors_origins:
        # Closed unless origins are named: browsers on other sites cannot call the API.
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "POST", "DELETE"],
            allow_headers=["Content-Type", "X-API-Key"],
            expose_headers=["Location"],
        )
    app.include_router(jobs.router)
    app.include_router(limits.router)
    app.include_router(health.router)
    # The web page (services/api/static/); mounted last so /v1, /healthz and /docs win.
    app.mount("/", StaticFiles(directory=STATIC_DIR, html=True), name="web")
    app.openapi = lambda: _openapi(app)  # type: ignore[method-assign]
    return app


def _renames_text() -> str:
    lines = [f"- `{old}` → {' or '.join(f'`{new}`' for new in news)}" for old, news in renamed_codes().items()]
    return "\n".join(lines) + "\n\n**1.0.0**: first release.\n"


def _without_null(model: dict[str, Any]) -> None:
    # A form field cannot be null: an optional one is left out, so the multipart schema must
    # not offer `null` (clients would send the text "null", which is no number).
    for prop in model.get("properties", {}).values():
        branches = [b for b in prop.get("anyOf", []) if b.get("type") != "null"]
        if "anyOf" in prop and len(branches) == 1:
            del prop["anyOf"]
            prop.update(branches[0])
        if prop.get("default", 0) is None:
            del prop["default"]


def _openapi(app: FastAPI) -> dict[str, Any]:
    # The job body is read by hand (one route, two content types), so its two schemas are
    # added to the components the generated document already holds.
    if app.openapi_schema:
        return app.openapi_schema
    schema = get_openapi(
        title=app.title,
        version=app.version,
        description=app.description,
        routes=app.routes,
        tags=app.openapi_tags,
        separate_input_output_schemas=False,
    )
    _, extra = models_json_schema(
        [(JobUpload, "validation"), (JobCreate, "validation"), (ErrorResponse, "validation")],
        ref_template="#/components/schemas/{model}",
    )
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    for name, definition in extra.get("$defs", {}).items():
        components.setdefault(name, definition)
    _without_null(components["JobUpload"])
    # Every code a response or a failed job can carry, with its status and its old names.
    components["ErrorResponse"]["x-error-codes"] = error_catalogue()
    app.openapi_schema = schema
    return schema
