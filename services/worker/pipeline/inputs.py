"""Stage 1 — inputs: decode images, calibrations and DEMs safely.

Images are decoded with Pillow, whose ``Image.open`` reads only the header, so the declared
size is refused before any pixel is decompressed (decompression bombs included).  Pillow
reduces 16-bit colour to 8 bits, so those files (only) are decoded a second time with
OpenCV once Pillow has verified the whole data stream.
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.geometry.dem import Dem
from shared.errors import (
    CalibrationError,
    ImageFormatError,
    ImageTooLargeError,
)
from shared.schemas import Calibration

#: Pillow format names accepted (MPO is the multi-picture JPEG many cameras write).
ACCEPTED_FORMATS = frozenset({"PNG", "JPEG", "MPO", "TIFF"})


def load_image(source: str | Path | bytes, *, name: str, max_pixels: int) -> npt.NDArray[np.uint8 | np.uint16]:
    """Decode a PNG, JPEG or TIFF image after checking its declared size.

    Parameters
    ----------
    source : str, Path or bytes
        A file path or the file's bytes.
    name : str
        Name used in error messages (the upload's file name or field).
    max_pixels : int
        Largest accepted width × height.

    Returns
    -------
    (H, W) or (H, W, 3) uint8 or uint16
        Pixels as decoded: grey stays single-channel, palette images are expanded to RGB,
        alpha is dropped, 16-bit files stay uint16.

    Raises
    ------
    ImageTooLargeError
        The header declares more than ``max_pixels`` pixels, or Pillow flags a decompression bomb.
    ImageFormatError
        The bytes are not a supported image, or are truncated or corrupt.
    """
    from PIL import Image, UnidentifiedImageError

    if isinstance(source, bytes):
        data = source
    else:
        try:
            data = Path(source).read_bytes()
        except OSError as exc:
            raise ImageFormatError(f"{name}: cannot read file ({exc.strerror})", file=name) from None
    try:
        im = Image.open(io.BytesIO(data))
    except Image.DecompressionBombError as exc:
        raise ImageTooLargeError(f"{name}: {exc}", file=name, max_pixels=max_pixels) from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise ImageFormatError(f"{name}: not a readable PNG, JPEG or TIFF image ({exc})", file=name) from None
    with im:
        width, height = im.size
        if width * height > max_pixels:
            raise ImageTooLargeError(
                f"{name}: {width}x{height} = {width * height} pixels exceeds the limit of {max_pixels}",
                file=name,
                width=width,
                height=height,
                max_pixels=max_pixels,
            )
        if im.format not in ACCEPTED_FORMATS:
            raise ImageFormatError(
                f"{name}: format {im.format} is not accepted (PNG, JPEG or TIFF)", file=name, format=im.format
            )
        wide_colour = _is_16bit_colour(im, data)
        try:
            im.load()
            arr = _pil_to_array(im, name)
        except Image.DecompressionBombError as exc:
            raise ImageTooLargeError(f"{name}: {exc}", file=name, max_pixels=max_pixels) from None
        except (OSError, SyntaxError, ValueError, EOFError) as exc:
            raise ImageFormatError(f"{name}: truncated or corrupt image data ({exc})", file=name) from None
    if wide_colour:
        arr = _decode_16bit_colour(data, name)
    return arr


def _is_16bit_colour(im: Any, data: bytes) -> bool:
    """Tell whether the file is 16-bit RGB(A) PNG/TIFF, which Pillow would reduce to 8 bits."""
    if im.format == "PNG":
        # IHDR: bytes 24 and 25 hold bit depth and colour type (2 = RGB, 6 = RGBA).
        return len(data) > 25 and data[24] == 16 and data[25] in (2, 6)
    if im.format == "TIFF":
        bits = im.tag_v2.get(258, ())
        bits = bits if isinstance(bits, tuple) else (bits,)
        return len(bits) >= 3 and 16 in bits
    return False


def _decode_16bit_colour(data: bytes, name: str) -> npt.NDArray[np.uint16]:
    import cv2

    buf = np.frombuffer(data, dtype=np.uint8)
    arr = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if arr is None or arr.ndim != 3 or arr.dtype != np.uint16:
        raise ImageFormatError(f"{name}: 16-bit colour image could not be decoded", file=name)
    # OpenCV returns BGR(A); the pipeline works in RGB.
    return np.ascontiguousarray(arr[:, :, 2::-1])


def _pil_to_array(im: Any, name: str) -> npt.NDArray[np.uint8 | np.uint16]:
    mode = im.mode
    if mode in ("L", "RGB"):
        return np.asarray(im)
    if mode in ("1", "LA"):
        return np.asarray(im.convert("L"))
    if mode in ("P", "PA", "RGBA", "RGBX", "CMYK", "YCbCr", "LAB", "HSV"):
        return np.asarray(im.convert("RGB"))
    if mode.startswith("I;16"):
        return np.asarray(im).astype(np.uint16)
    if mode == "I":
        arr = np.asarray(im)
        if arr.size and (arr.min() < 0 or arr.max() > 65535):
            raise ImageFormatError(f"{name}: 32-bit integer pixels outside 0..65535", file=name, mode=mode)
        return arr.astype(np.uint16)
    raise ImageFormatError(f"{name}: pixel mode {mode} is not supported (8/16-bit grey or RGB)", file=name, mode=mode)


def load_dem(path: str | Path, *, max_pixels: int) -> Dem:
    """Read an uploaded GeoTIFF DEM (an orbital terrain model, or a ``dem.tif`` marsprint wrote).

    Parameters
    ----------
    path : str or Path
    max_pixels : int
        Largest accepted width × height (checked from the header, before any cell is read).

    Returns
    -------
    Dem
        Heights in metres, rows northward, cells square in metres; a one-band file has every
        valid cell measured and no sigma.

    Raises
    ------
    DemError
        ``invalid_dem``: not a readable GeoTIFF; its subclasses name the rest:
        ``dem_too_large``, ``dem_bands_unsupported`` (several bands that are not marsprint's),
        ``dem_not_georeferenced`` (no transform, rotated, non-square or degree cells) and
        ``dem_no_data`` (every cell nodata).
    """
    from services.worker.pipeline.demfiles import read_dem_geotiff

    return read_dem_geotiff(Path(path), max_pixels=max_pixels)


def load_calibration(source: str | Path | bytes | dict[str, Any]) -> Calibration:
    """Read a calibration JSON (the study's format, optionally with Middlebury's ndisp/doffs).

    Parameters
    ----------
    source : str, Path, bytes or dict
        A path; JSON text (a str starting with ``{``) or bytes; or the parsed mapping.

    Returns
    -------
    Calibration

    Raises
    ------
    CalibrationError
        Unreadable file, invalid JSON or UTF-8, missing keys or non-physical values (each
        bad key is named).
    """
    if isinstance(source, dict):
        return Calibration.parse(source)
    if isinstance(source, bytes):
        text_bytes, where = source, "calibration"
    elif isinstance(source, str) and source.lstrip().startswith("{"):
        text_bytes, where = source.encode("utf-8"), "calibration"
    else:
        where = str(source)
        try:
            text_bytes = Path(source).read_bytes()
        except OSError as exc:
            raise CalibrationError(f"{where}: cannot read calibration ({exc.strerror})", file=where) from None
    try:
        data = json.loads(text_bytes.decode("utf-8"))
    except UnicodeDecodeError:
        raise CalibrationError(f"{where}: calibration is not UTF-8 text", file=where) from None
    except json.JSONDecodeError as exc:
        raise CalibrationError(
            f"{where}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}", file=where
        ) from None
    return Calibration.parse(data)
