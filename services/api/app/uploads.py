"""Reading a job request: multipart uploads and rover JSON, checked before anything is stored.

Images are checked from their first bytes only: the kind is sniffed from the magic number (never
the file name or the declared content type) and the pixel dimensions are read from the header by
Pillow's lazy ``Image.open``, which decodes no pixel data, so a decompression bomb is refused
before it costs memory.  Full decoding is the worker's business.
"""

from __future__ import annotations

import io
import json
import struct
import warnings
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any

import pydantic_core
from pydantic import ValidationError
from starlette.datastructures import UploadFile
from starlette.requests import Request
from starlette.types import Message

from services.api.app.errors import describe_validation_errors
from shared.config import Settings
from shared.errors import (
    CalibrationError,
    ImageFormatError,
    ImageSizeMismatchError,
    ImageTooLargeError,
    InvalidRequestError,
    UploadTooLargeError,
)
from shared.schemas import Calibration, JobCreate, JobOptions

#: Magic numbers of the accepted image kinds → stored extension.
_MAGIC: tuple[tuple[bytes, str], ...] = (
    (b"\x89PNG\r\n\x1a\n", "png"),
    (b"\xff\xd8\xff", "jpg"),
    (b"II*\x00", "tif"),
    (b"MM\x00*", "tif"),
)
_PIL_FORMAT = {"png": "PNG", "jpg": "JPEG", "tif": "TIFF"}
_FILE_FIELDS = ("left", "right", "calibration")
#: Multipart framing and the small option fields on top of the files themselves.
_FORM_OVERHEAD_BYTES = 256 * 1024


@dataclass(frozen=True)
class ImageInfo:
    """What the header says about one uploaded image."""

    ext: str
    width: int
    height: int


@dataclass(frozen=True)
class UploadRequest:
    """A checked upload: image bytes, their kinds, the calibration and the options."""

    left: bytes
    right: bytes
    left_info: ImageInfo
    right_info: ImageInfo
    calibration: bytes | None
    options: JobOptions


def sniff_image(data: bytes, name: str) -> str:
    """Return the extension (``png``/``jpg``/``tif``) the bytes' magic number names.

    Raises
    ------
    ImageFormatError
        When the bytes are not PNG, JPEG or TIFF (whatever the file is called).
    """
    for magic, ext in _MAGIC:
        if data.startswith(magic):
            return ext
    raise ImageFormatError(f"{name} is not a PNG, JPEG or TIFF image (content sniffed from its bytes)", name=name)


def image_info(data: bytes, name: str, *, max_pixels: int, max_bytes: int) -> ImageInfo:
    """Sniff the kind and read width × height from the header, enforcing the limits.

    Raises
    ------
    ImageTooLargeError
        Above ``max_bytes`` or ``max_pixels`` (declared dimensions count, not decoded ones).
    ImageFormatError
        Unsupported kind, or a header Pillow cannot read.
    """
    if len(data) > max_bytes:
        raise ImageTooLargeError(f"{name} is {len(data)} bytes; the limit is {max_bytes}", name=name)
    ext = sniff_image(data, name)
    width, height = _png_size(data, name) if ext == "png" else _pillow_size(data, ext, name, max_pixels)
    if width < 2 or height < 2:
        raise ImageFormatError(f"{name} is {width}x{height}; a stereo image needs at least 2x2 pixels", name=name)
    if width * height > max_pixels:
        raise ImageTooLargeError(
            f"{name} is {width}x{height} = {width * height} pixels; the limit is {max_pixels}",
            name=name,
            width=width,
            height=height,
        )
    return ImageInfo(ext, width, height)


def _png_size(data: bytes, name: str) -> tuple[int, int]:
    # IHDR is the first chunk at a fixed offset: reading it directly also sizes a truncated
    # file, so a bomb's declared dimensions are refused even when no pixel data follows.
    if len(data) < 24 or data[12:16] != b"IHDR":
        raise ImageFormatError(f"{name}: PNG without an IHDR header", name=name)
    width, height = struct.unpack(">II", data[16:24])
    return int(width), int(height)


def _pillow_size(data: bytes, ext: str, name: str, max_pixels: int) -> tuple[int, int]:
    from PIL import Image

    try:
        with warnings.catch_warnings():
            # The pixel limit below is ours; Pillow's own bomb warning would only duplicate it.
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(io.BytesIO(data), formats=[_PIL_FORMAT[ext]]) as img:
                width, height = img.size
    except Image.DecompressionBombError:
        raise ImageTooLargeError(f"{name} declares far more than {max_pixels} pixels", name=name) from None
    except (OSError, ValueError, SyntaxError):
        raise ImageFormatError(f"{name}: unreadable {ext} header", name=name) from None
    return int(width), int(height)


def parse_calibration(data: bytes) -> Calibration:
    """Decode and validate calibration JSON.

    Raises
    ------
    CalibrationError
        Not UTF-8, not JSON, not an object, or values missing / non-physical.
    """
    try:
        parsed = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise CalibrationError("calibration is not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise CalibrationError(f"calibration is not valid JSON: {exc.msg} at line {exc.lineno}") from None
    return Calibration.parse(parsed)


def parse_options(fields: dict[str, Any]) -> JobOptions:
    """Validate option fields, raising :class:`InvalidRequestError` naming each bad one."""
    try:
        return JobOptions.model_validate(fields)
    except ValidationError as exc:
        raise InvalidRequestError(describe_validation_errors(exc.errors())) from None


def _limited_receive(request: Request, limit: int) -> Callable[[], Awaitable[Message]]:
    # Counting while the body streams in refuses an oversized (or chunked, length-less) upload
    # before it fills the disk, instead of after the multipart parser has spooled all of it.
    received = 0

    async def receive() -> Message:
        nonlocal received
        message = await request.receive()
        if message["type"] == "http.request":
            received += len(message.get("body", b""))
            if received > limit:
                raise UploadTooLargeError(f"request body exceeds {limit} bytes")
        return message

    return receive


def _check_declared_length(request: Request, limit: int) -> None:
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise UploadTooLargeError(f"request body is {declared} bytes; the limit is {limit}")


async def read_body_limited(request: Request, limit: int) -> bytes:
    """Return the whole request body, refusing more than ``limit`` bytes."""
    _check_declared_length(request, limit)
    limited = Request(request.scope, receive=_limited_receive(request, limit))
    return b"".join([chunk async for chunk in limited.stream()])


async def _read_part(value: UploadFile | str, name: str, limit: int) -> bytes:
    if isinstance(value, str):
        data = value.encode("utf-8")
    else:
        data = await value.read(limit + 1)
    if len(data) > limit:
        raise UploadTooLargeError(f"{name} exceeds {limit} bytes")
    return data


def _option_fields(form: Any) -> dict[str, Any]:
    fields: dict[str, Any] = {}
    for key in form.keys():
        if key in _FILE_FIELDS:
            continue
        values = [v for v in form.getlist(key) if isinstance(v, str)]
        if len(values) != len(form.getlist(key)):
            raise InvalidRequestError(f"{key}: must be a text field, not a file")
        if key == "formats":
            items: list[Any] = []
            for v in values:
                # Clients send lists as repeated fields, comma lists or a JSON array.
                items += json.loads(v) if v.strip().startswith("[") else [s for s in v.split(",") if s.strip()]
            fields[key] = [str(i).strip() for i in items]
        elif values:
            # An empty value is refused like any other non-number, not taken as "the default":
            # `print_size_mm=` from a broken script must not quietly print at 120 mm.
            fields[key] = values[-1]
    return fields


async def read_upload(request: Request, settings: Settings) -> UploadRequest:
    """Parse and check a multipart job request.

    Raises
    ------
    UploadTooLargeError, ImageTooLargeError, ImageFormatError, ImageSizeMismatchError,
    CalibrationError, InvalidRequestError
        Each naming the offending part.
    """
    limit = 2 * settings.max_upload_bytes + settings.max_calibration_bytes + _FORM_OVERHEAD_BYTES
    _check_declared_length(request, limit)
    limited = Request(request.scope, receive=_limited_receive(request, limit))
    form = await limited.form(max_files=len(_FILE_FIELDS), max_fields=64, max_part_size=64 * 1024)
    try:
        missing = [name for name in ("left", "right") if name not in form]
        if missing:
            raise InvalidRequestError(f"missing image field(s): {', '.join(missing)}")
        try:
            options = parse_options(_option_fields(form))
        except json.JSONDecodeError as exc:
            raise InvalidRequestError(f"formats: not a JSON array ({exc.msg})") from None
        images = {}
        for eye in ("left", "right"):
            images[eye] = await _read_part(form[eye], eye, settings.max_upload_bytes)
        infos = {
            eye: image_info(data, eye, max_pixels=settings.max_image_pixels, max_bytes=settings.max_upload_bytes)
            for eye, data in images.items()
        }
        if (infos["left"].width, infos["left"].height) != (infos["right"].width, infos["right"].height):
            raise ImageSizeMismatchError(
                f"left is {infos['left'].width}x{infos['left'].height} but right is "
                f"{infos['right'].width}x{infos['right'].height}"
            )
        calibration = None
        raw_calib = form.get("calibration")
        if raw_calib is not None and raw_calib != "":
            calibration = await _read_part(raw_calib, "calibration", settings.max_calibration_bytes)
            parse_calibration(calibration)
        return UploadRequest(images["left"], images["right"], infos["left"], infos["right"], calibration, options)
    finally:
        await form.close()


async def read_rover_request(request: Request, settings: Settings) -> JobCreate:
    """Parse a JSON rover request, raising :class:`InvalidRequestError` on bad JSON or fields."""
    body = await read_body_limited(request, settings.max_json_body_bytes)
    try:
        data = pydantic_core.from_json(body)
    except ValueError as exc:
        # Not UTF-8, not JSON, or nested past the parser's depth limit.
        raise InvalidRequestError(f"body is not valid JSON: {exc}") from None
    try:
        # Strict: JSON carries types, so `"sol": false` or `"print_size_mm": "100"` is refused as
        # the document says, not coerced (form fields, being text, are parsed laxly instead).
        return JobCreate.model_validate_json(pydantic_core.to_json(_integral_floats_as_ints(data)), strict=True)
    except ValidationError as exc:
        raise InvalidRequestError(describe_validation_errors(exc.errors())) from None


def _integral_floats_as_ints(value: Any) -> Any:
    # JSON Schema counts 1081.0 as the integer 1081; pydantic's strict mode would refuse it.
    if isinstance(value, float) and value.is_integer():
        return int(value)
    if isinstance(value, dict):
        return {key: _integral_floats_as_ints(item) for key, item in value.items()}
    if isinstance(value, list):
        return [_integral_floats_as_ints(item) for item in value]
    return value
