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
    CameraModelError,
    CameraModelRequiredError,
    ImageFormatError,
    ImageSizeMismatchError,
    ImageTooLargeError,
    InvalidRequestError,
    TooManyPairsError,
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
_FILE_FIELDS = ("left", "right", "calibration", "left_model", "right_model", "dem")
#: Multipart framing and the small option fields on top of the files themselves.
_FORM_OVERHEAD_BYTES = 256 * 1024


@dataclass(frozen=True)
class ImageInfo:
    """What the header says about one uploaded image."""

    ext: str
    width: int
    height: int


@dataclass(frozen=True)
class UploadedModel:
    """A camera model as uploaded: its bytes and the kind it is stored as (``json`` or ``lbl``)."""

    data: bytes
    ext: str


@dataclass(frozen=True)
class UploadedPair:
    """One further pair of a multi-pair upload (each has its camera models)."""

    left: bytes
    right: bytes
    left_info: ImageInfo
    right_info: ImageInfo
    left_model: UploadedModel
    right_model: UploadedModel


@dataclass(frozen=True)
class UploadRequest:
    """A checked upload: image bytes, their kinds, the calibration and the options.

    A multi-pair upload fills ``pairs`` (every pair, the first included); a DEM upload fills
    ``dem`` and leaves the images empty.
    """

    left: bytes
    right: bytes
    left_info: ImageInfo | None
    right_info: ImageInfo | None
    calibration: bytes | None
    options: JobOptions
    left_model: UploadedModel | None = None
    right_model: UploadedModel | None = None
    pairs: tuple[UploadedPair, ...] = ()
    dem: bytes | None = None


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
    ImageTooLargeError.check(name, width, height, max_pixels)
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
        elif key == "region" and values:
            # An object-valued option: sent as JSON text ({"e_min": …, "e_max": …, "n_min": …, "n_max": …}).
            try:
                region = json.loads(values[-1])
            except RecursionError:
                raise InvalidRequestError("region: nested too deeply to be a region") from None
            if not isinstance(region, dict):
                # Leave the field out for no region: in a form, "null" is also just four letters.
                raise InvalidRequestError('region: a JSON object {"e_min", "e_max", "n_min", "n_max"} (metres)')
            fields[key] = region
        elif values:
            # An empty value is refused like any other non-number, not taken as "the default":
            # `print_size_mm=` from a broken script must not quietly print at 120 mm.
            fields[key] = values[-1]
    return fields


def sniff_camera_model(data: bytes, name: str) -> UploadedModel:
    """Check an uploaded camera model's kind from its text: model/record JSON, or a PDS3 label.

    The API has no numerical stack: the worker parses the model (``invalid_camera_model`` then).

    Raises
    ------
    CameraModelError
        Not UTF-8, or neither a JSON object nor a label with a geometric camera model group.
    """
    try:
        text = data.decode("utf-8").lstrip("\ufeff \t\r\n")
    except UnicodeDecodeError:
        raise CameraModelError(f"{name} is not UTF-8 text (model JSON or PDS3 label)", name=name) from None
    if text.startswith("{"):
        try:
            parsed = json.loads(text)
        except json.JSONDecodeError as exc:
            raise CameraModelError(f"{name} is not valid JSON: {exc.msg} at line {exc.lineno}", name=name) from None
        if not isinstance(parsed, dict):
            raise CameraModelError(f"{name} must be a JSON object", name=name)
        return UploadedModel(data, "json")
    if "MODEL_COMPONENT" in text or "GEOMETRIC_CAMERA_MODEL" in text:
        return UploadedModel(data, "lbl")
    raise CameraModelError(
        f"{name} is neither camera-model JSON nor a PDS3 label with a GEOMETRIC_CAMERA_MODEL group", name=name
    )


async def read_upload(request: Request, settings: Settings) -> UploadRequest:
    """Parse and check a multipart job request: one pair, several pairs with camera models, or a DEM.

    Raises
    ------
    UploadTooLargeError, ImageTooLargeError, ImageFormatError, ImageSizeMismatchError,
    CalibrationError, CameraModelError, CameraModelRequiredError, TooManyPairsError, InvalidRequestError
        Each naming the offending part.
    """
    cap = settings.max_pairs_per_job
    limit = settings.max_request_bytes + _FORM_OVERHEAD_BYTES
    _check_declared_length(request, limit)
    limited = Request(request.scope, receive=_limited_receive(request, limit))
    # One file field more than a full job would need: a request past the cap is answered
    # too_many_pairs (below), not a parser error.
    form = await limited.form(max_files=4 * cap + 6, max_fields=64 + 4 * cap, max_part_size=64 * 1024)
    try:
        try:
            options = parse_options(_option_fields(form))
        except json.JSONDecodeError as exc:
            raise InvalidRequestError(f"formats or region: not valid JSON ({exc.msg})") from None
        if "dem" in form:
            return await _read_dem(form, options, settings)
        if len(form.getlist("left")) > 1 or len(form.getlist("right")) > 1:
            return await _read_pairs(form, options, settings)
        missing = [name for name in ("left", "right") if name not in form]
        if missing:
            raise InvalidRequestError(f"missing image field(s): {', '.join(missing)}")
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
        models = await _read_models(form, 0, settings)
        return UploadRequest(
            images["left"],
            images["right"],
            infos["left"],
            infos["right"],
            calibration,
            options,
            left_model=models[0] if models else None,
            right_model=models[1] if models else None,
        )
    finally:
        await form.close()


async def _read_models(form: Any, index: int, settings: Settings) -> tuple[UploadedModel, UploadedModel] | None:
    lefts, rights = form.getlist("left_model"), form.getlist("right_model")
    if index >= len(lefts) and index >= len(rights):
        return None
    if index >= len(lefts) or index >= len(rights):
        eye = "left" if index >= len(lefts) else "right"
        raise CameraModelRequiredError(f"pair {index} has a camera model for one eye only: add its {eye}_model")
    limit = settings.max_camera_model_bytes
    left = sniff_camera_model(await _read_part(lefts[index], "left_model", limit), f"left_model of pair {index}")
    right = sniff_camera_model(await _read_part(rights[index], "right_model", limit), f"right_model of pair {index}")
    return left, right


async def _read_pairs(form: Any, options: JobOptions, settings: Settings) -> UploadRequest:
    lefts, rights = form.getlist("left"), form.getlist("right")
    if len(lefts) != len(rights):
        raise InvalidRequestError(f"{len(lefts)} left images but {len(rights)} right images: send them in pairs")
    if len(lefts) > settings.max_pairs_per_job:
        raise TooManyPairsError(
            f"{len(lefts)} pairs; this deployment fuses at most {settings.max_pairs_per_job} per job",
            pairs=len(lefts),
            limit=settings.max_pairs_per_job,
        )
    if form.get("calibration") not in (None, ""):
        raise InvalidRequestError("calibration: a multi-pair upload brings camera models, one pair per model set")
    pairs = []
    for index, (raw_left, raw_right) in enumerate(zip(lefts, rights, strict=True)):
        models = await _read_models(form, index, settings)
        if models is None:
            raise CameraModelRequiredError(
                f"pair {index} has no camera models: pairs are fused in their rover frame, which only "
                "CAHV/CAHVOR/CAHVORE models give (send left_model and right_model for every pair)",
                pair=index,
            )
        data = {}
        for eye, raw in (("left", raw_left), ("right", raw_right)):
            data[eye] = await _read_part(raw, f"{eye} of pair {index}", settings.max_upload_bytes)
        limits = {"max_pixels": settings.max_image_pixels, "max_bytes": settings.max_upload_bytes}
        info = {eye: image_info(b, f"{eye} of pair {index}", **limits) for eye, b in data.items()}
        if (info["left"].width, info["left"].height) != (info["right"].width, info["right"].height):
            raise ImageSizeMismatchError(f"pair {index}: left and right images differ in size")
        pairs.append(UploadedPair(data["left"], data["right"], info["left"], info["right"], *models))
    first = pairs[0]
    return UploadRequest(first.left, first.right, first.left_info, first.right_info, None, options, pairs=tuple(pairs))


async def _read_dem(form: Any, options: JobOptions, settings: Settings) -> UploadRequest:
    if any(name in form for name in ("left", "right")):
        raise InvalidRequestError("dem: send a DEM or images, not both")
    data = await _read_part(form["dem"], "dem", settings.max_upload_bytes)
    if not (data.startswith(b"II*\x00") or data.startswith(b"MM\x00*") or data[:4] in (b"II+\x00", b"MM\x00+")):
        raise ImageFormatError("dem is not a GeoTIFF (content sniffed from its bytes)", name="dem")
    return UploadRequest(b"", b"", None, None, None, options, dem=data)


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
