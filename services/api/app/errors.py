"""The one place errors become HTTP responses: ``{"code": ..., "detail": ...}``, never a traceback.

Every error class lives in ``shared.errors`` with its code; :data:`HTTP_STATUS` below is the only
table of the status each is answered with (a class without an entry takes its nearest base's).
Framework refusals (routing, multipart parsing, validation) and a Redis outage are translated to
the same family; anything unexpected is logged with its traceback and answered with a bare
``internal_error``.  :func:`error_catalogue` lists every code for the OpenAPI document.
"""

from __future__ import annotations

import logging
import re
from typing import Any

import redis
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from shared.errors import (
    ERROR_CODES,
    ArtifactMissingError,
    ArtifactNotProducedError,
    CancelledError,
    HttpError,
    ImageFormatError,
    ImageTooLargeError,
    InternalError,
    InvalidRequestError,
    JobFinishedError,
    JobNotFoundError,
    JobNotSucceededError,
    JobStoreUnavailableError,
    JobTimeoutError,
    MalformedRequestError,
    MarsprintError,
    MethodNotAllowedError,
    NoStereoPartnerError,
    PathNotFoundError,
    PipelineError,
    QueueUnavailableError,
    QuotaExceededError,
    SourceError,
    SourceHostNotAllowedError,
    SourceNotFoundError,
    SourceTimeoutError,
    StageError,
    StorageError,
    ThumbnailOnlyError,
    UnauthorizedError,
    UnknownArtifactError,
    UnsupportedContentTypeError,
    UploadTooLargeError,
    validation_problems,
)
from shared.schemas import ErrorResponse

logger = logging.getLogger("marsprint.api")

#: HTTP status of each error (subclasses inherit their base's unless listed).  Pipeline errors
#: reach a response when raised while checking a request (an upload's images or calibration);
#: the worker records the same codes on failed jobs (services/worker/failures.py).
HTTP_STATUS: dict[type[MarsprintError], int] = {
    MarsprintError: 500,
    InternalError: 500,
    # the pipeline's verdicts on the input: the request was well-formed but unusable
    PipelineError: 422,
    ImageFormatError: 415,
    ImageTooLargeError: 413,
    StageError: 500,
    CancelledError: 409,
    SourceError: 502,
    SourceTimeoutError: 504,
    SourceHostNotAllowedError: 400,
    SourceNotFoundError: 404,
    NoStereoPartnerError: 404,
    ThumbnailOnlyError: 422,
    # the job service
    StorageError: 503,
    ArtifactMissingError: 404,
    JobStoreUnavailableError: 503,
    QueueUnavailableError: 503,
    JobTimeoutError: 504,
    # requests
    MalformedRequestError: 400,
    UnauthorizedError: 401,
    JobNotFoundError: 404,
    UnknownArtifactError: 404,
    ArtifactNotProducedError: 404,
    PathNotFoundError: 404,
    MethodNotAllowedError: 405,
    JobNotSucceededError: 409,
    JobFinishedError: 409,
    UploadTooLargeError: 413,
    UnsupportedContentTypeError: 415,
    InvalidRequestError: 422,
    QuotaExceededError: 429,
    HttpError: 400,
}

#: Error classes for HTTP refusals raised by Starlette itself (routing, multipart parsing).
_FRAMEWORK_ERRORS: dict[int, type[MarsprintError]] = {
    400: MalformedRequestError,
    401: UnauthorizedError,
    404: PathNotFoundError,
    405: MethodNotAllowedError,
    413: UploadTooLargeError,
    415: UnsupportedContentTypeError,
}


def http_status(error: type[MarsprintError]) -> int:
    """Status an error class is answered with (its own entry, or its nearest base's)."""
    for klass in error.__mro__:
        if klass in HTTP_STATUS:
            return HTTP_STATUS[klass]
    raise TypeError(f"{error.__name__} is not a MarsprintError")


def error_catalogue() -> list[dict[str, Any]]:
    """Every error code, for the spec's ``x-error-codes``: status, meaning, old names."""
    return [
        {
            "code": code,
            "status": http_status(klass),
            "description": (klass.__doc__ or "").strip().splitlines()[0],
            "renamed_from": list(klass.renamed_from),
        }
        for code, klass in sorted(ERROR_CODES.items())
    ]


def renamed_codes() -> dict[str, list[str]]:
    """Old code → the code(s) that replaced it (a split old code lists several)."""
    renames: dict[str, list[str]] = {}
    for code, klass in sorted(ERROR_CODES.items()):
        for old in klass.renamed_from:
            renames.setdefault(old, []).append(code)
    return dict(sorted(renames.items()))


def error_response(description: str) -> dict[str, Any]:
    """Return an OpenAPI response entry for the error shape (always JSON, whatever the route serves)."""
    return {
        "description": description,
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/ErrorResponse"}}},
    }


#: Error responses every job route may give, for the OpenAPI document.
ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    401: error_response("API keys are configured and the request carries none of them."),
    422: error_response("A field is missing, unknown or out of range."),
    500: error_response("Unexpected server error (no details are exposed)."),
}


def error_body(error: type[MarsprintError], detail: str) -> dict[str, str]:
    """Return the error JSON object for an error class and a detail."""
    return ErrorResponse(code=error.code, detail=detail).model_dump()


def _answer(error: type[MarsprintError], detail: str, headers: dict[str, str] | None = None) -> JSONResponse:
    status = http_status(error)
    if status == 401:
        headers = {**(headers or {}), "WWW-Authenticate": "ApiKey"}
    return JSONResponse(error_body(error, detail), status_code=status, headers=headers or None)


def describe_validation_errors(errors: Any) -> str:
    """One line naming every offending field: ``'print_size_mm: Input should be ≤ 1000; ...'``."""
    return "; ".join(validation_problems(errors)) or "invalid request"


_METHODS = ("get", "put", "post", "delete", "options", "head", "patch", "trace")


def documented_methods(app: FastAPI, path: str) -> list[str]:
    """Methods the OpenAPI document lists for the path template matching ``path`` (empty if none)."""
    for template, item in app.openapi().get("paths", {}).items():
        pattern = "".join(
            "[^/]+" if part.startswith("{") else re.escape(part) for part in re.split(r"(\{[^}]+\})", template)
        )
        if re.fullmatch(pattern, path):
            return sorted(method.upper() for method in item if method in _METHODS)
    return []


def install_error_handlers(app: FastAPI) -> None:
    """Register the handlers mapping every exception type to the one error shape."""

    @app.exception_handler(MarsprintError)
    async def _marsprint_error(_: Request, exc: MarsprintError) -> JSONResponse:
        return _answer(type(exc), exc.detail)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(_: Request, exc: RequestValidationError) -> JSONResponse:
        return _answer(InvalidRequestError, describe_validation_errors(exc.errors()))

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        error = _FRAMEWORK_ERRORS.get(exc.status_code, HttpError)
        headers = dict(getattr(exc, "headers", None) or {})
        if exc.status_code == 405:
            # The web page's catch-all mount answers method mismatches on API paths too, naming
            # its own methods; clients must see the methods the API path really has.
            allowed = documented_methods(app, request.url.path)
            if allowed:
                headers["Allow"] = ", ".join(allowed)
        # The framework's own status stands (an unlisted one keeps its number under http_error).
        body = error_body(error, str(exc.detail))
        return JSONResponse(body, status_code=exc.status_code, headers=headers or None)

    @app.exception_handler(redis.RedisError)
    async def _job_store_down(_: Request, exc: redis.RedisError) -> JSONResponse:
        logger.warning("job store unavailable: %s", exc)
        return _answer(JobStoreUnavailableError, "the job store is unreachable")

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        logger.exception("unhandled error on %s %s", request.method, request.url.path)
        return _answer(InternalError, "internal server error")
