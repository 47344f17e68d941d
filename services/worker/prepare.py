"""The worker layer's half of a job: decode uploads, fetch rover pairs, build the run context from ``Settings``.

The Celery task and the CLI call these, then ``pipeline.run.reconstruct(job, ctx)``: file
decoding (with the deployment's pixel limit), rover fetching (network, through ``sources``),
resolving the learned matchers' weights (through ``weights``) and the translation of
``MARSPRINT_*`` settings into the pipeline's typed arguments happen here, so the pipeline
itself reads no settings and does no I/O but writing its artifacts.

Owns the decoders of uploaded files (:func:`load_image`, :func:`load_calibration`,
:func:`load_dem`).  Images are decoded with Pillow, whose ``Image.open`` reads only the
header, so the declared size is refused before any pixel is decompressed (decompression bombs
included).  Pillow reduces 16-bit colour to 8 bits, so those files (only) are decoded a second
time with OpenCV once Pillow has verified the whole data stream.
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from shared.config import Settings
from shared.errors import CalibrationError, CancelledError, ImageFormatError, ImageTooLargeError
from shared.schemas import Calibration, JobOptions, StereoMethod

if TYPE_CHECKING:
    from services.worker.pipeline.geometry.dem import Dem
    from services.worker.pipeline.learned.runtime import LearnedConfig
    from services.worker.pipeline.progress import CancelFn, ProgressFn
    from services.worker.pipeline.run import RunContext, RunInput
    from shared.schemas import RoverSource


#: The stereo methods that run a network (and so need a LearnedConfig's weights or cache).
_LEARNED = frozenset({StereoMethod.raft, StereoMethod.raft_realtime, StereoMethod.psmnet, StereoMethod.mccnn})


def learned_config(
    settings: Settings, method: StereoMethod | None = None, *, raft_weights: str | None = None
) -> LearnedConfig:
    """Return the learned matchers' configuration for a job whose stereo method is ``method``.

    Only the weights ``method`` runs are resolved to local, hash-checked files (a RAFT-Stereo
    URL is fetched once into ``weights_dir/raft/``): a job with another method touches no
    network and needs no weights.  ``raft_weights`` overrides ``MARSPRINT_RAFT_WEIGHTS``; the
    networks are kept in this process's :data:`services.worker.weights.MODELS` (a classical
    method's configuration names the device only).

    Raises
    ------
    MissingWeightsError
        ``raft*`` without a checkpoint, or its file absent or not downloadable.
    ExtrasMissingError
        ``psmnet`` before ``scripts/setup_extras.sh``.
    InvalidWeightsError
        A SHA-256 mismatch.
    """
    from services.worker.pipeline.learned.runtime import LearnedConfig

    if method not in _LEARNED:  # a classical matcher (or no stereo): no weights, no networks to keep
        return LearnedConfig(device=settings.device)
    from services.worker import weights

    raft = psmnet = None
    if method in (StereoMethod.raft, StereoMethod.raft_realtime):
        raft = weights.resolve_raft_weights(
            raft_weights or settings.raft_weights,
            sha256=settings.raft_weights_sha256,
            weights_dir=settings.weights_dir,
        )
    elif method is StereoMethod.psmnet:
        psmnet = weights.psmnet_weights_path(settings.weights_dir)
    return LearnedConfig(raft_weights=raft, psmnet_weights=psmnet, device=settings.device, models=weights.MODELS)


def run_context(
    settings: Settings,
    options: JobOptions,
    out_dir: Path,
    *,
    progress: ProgressFn | None = None,
    should_cancel: CancelFn | None = None,
    learned: LearnedConfig | None = None,
) -> RunContext:
    """Return a run context with the deployment's limits and learned-matcher configuration.

    Without ``learned``, the weights of ``options.stereo`` are resolved here (see
    :func:`learned_config`), so missing or bad weights fail the job before it starts.  The API
    checks uploads against the same ``Settings`` values, so the worker never accepts what the
    API would refuse, nor the reverse.
    """
    from services.worker.pipeline.progress import never_cancel, no_progress
    from services.worker.pipeline.run import RunContext

    return RunContext(
        options=options,
        out_dir=out_dir,
        max_work_pixels=settings.max_work_pixels,
        learned=learned if learned is not None else learned_config(settings, options.stereo),
        progress=progress or no_progress,
        should_cancel=should_cancel or never_cancel,
    )


def load_pair(left: Path, right: Path, calibration: Path | None, settings: Settings) -> RunInput:
    """Decode a rectified pair (and its calibration JSON) from files, refusing oversized images."""
    from services.worker.pipeline.run import RunInput

    limit = settings.max_image_pixels
    return RunInput(
        left=load_image(left, name="left", max_pixels=limit),
        right=load_image(right, name="right", max_pixels=limit),
        calibration=None if calibration is None else load_calibration(calibration),
    )


def load_raw_pair(left: Path, right: Path, left_model: Path, right_model: Path, settings: Settings) -> RunInput:
    """Decode raw frames and read their CAHV/CAHVOR/CAHVORE models (record JSON, PDS3 label, model JSON)."""
    from services.worker.pipeline.camera import load_camera_model
    from services.worker.pipeline.run import RunInput

    limit = settings.max_image_pixels
    pose = rover_pose_from_file(left_model)
    return RunInput(
        left=load_image(left, name="left", max_pixels=limit),
        right=load_image(right, name="right", max_pixels=limit),
        camera_models=(load_camera_model(left_model), load_camera_model(right_model)),
        source=pose or None,
    )


def rover_pose_from_file(path: Path) -> dict[str, Any]:
    """Site, drive, rover position and attitude of a raw-image API record file ({} for other files).

    The keys are those of :func:`~services.worker.pipeline.camera.parsers.record_rover_pose`;
    a PDS3 label or a bare model JSON names no rover pose, so it gives none.
    """
    from services.worker.pipeline.camera.parsers import record_rover_pose

    try:
        data = json.loads(Path(path).read_text(encoding="utf-8", errors="replace"))
    except (OSError, ValueError):
        return {}
    return record_rover_pose(data) if isinstance(data, dict) else {}


def fetch_rover_pair(
    source: RoverSource,
    settings: Settings,
    out_dir: Path,
    *,
    progress: ProgressFn | None = None,
    should_cancel: CancelFn | None = None,
) -> RunInput:
    """Fetch a rover pair by sol and spacecraft clock into ``out_dir`` and decode it with its models.

    Raises
    ------
    SourceError
        The archive could not deliver the pair (its subclass says why).
    CancelledError
        The job was cancelled while fetching.
    """
    from services.worker import sources
    from services.worker.pipeline.run import RunInput

    if progress is not None:
        progress("fetch", 0.0)
    fetched = sources.fetch_stereo_pair(
        source.mission.value, source.sol, source.sclk, source.camera.value, settings=settings, out_dir=out_dir
    )
    if should_cancel is not None and should_cancel():
        raise CancelledError("job cancelled after fetching the images", stage="fetch")
    limit = settings.max_image_pixels
    from services.worker.pipeline.camera.parsers import record_rover_pose

    provenance = {
        "mission": source.mission.value,
        "sol": source.sol,
        "sclk": str(source.sclk),
        "camera": source.camera.value,
        **fetched.ids,
        # Where the rover stood: the frame the pair's points share with other pairs (mosaics).
        **record_rover_pose(fetched.left_record),
    }
    return RunInput(
        left=load_image(fetched.left_path, name="left", max_pixels=limit),
        right=load_image(fetched.right_path, name="right", max_pixels=limit),
        camera_models=(fetched.left_model, fetched.right_model),
        source=provenance,
    )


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
            raise ImageFormatError(f"{name}: cannot read file ({exc.strerror})", name=name) from None
    try:
        im = Image.open(io.BytesIO(data))
    except Image.DecompressionBombError as exc:
        raise ImageTooLargeError(f"{name}: {exc}", name=name, max_pixels=max_pixels) from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise ImageFormatError(f"{name}: not a readable PNG, JPEG or TIFF image ({exc})", name=name) from None
    with im:
        width, height = im.size
        ImageTooLargeError.check(name, width, height, max_pixels)
        if im.format not in ACCEPTED_FORMATS:
            raise ImageFormatError(
                f"{name}: format {im.format} is not accepted (PNG, JPEG or TIFF)", name=name, format=im.format
            )
        wide_colour = _is_16bit_colour(im, data)
        try:
            im.load()
            arr = _pil_to_array(im, name)
        except Image.DecompressionBombError as exc:
            raise ImageTooLargeError(f"{name}: {exc}", name=name, max_pixels=max_pixels) from None
        except (OSError, SyntaxError, ValueError, EOFError) as exc:
            raise ImageFormatError(f"{name}: truncated or corrupt image data ({exc})", name=name) from None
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
        raise ImageFormatError(f"{name}: 16-bit colour image could not be decoded", name=name)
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
            raise ImageFormatError(f"{name}: 32-bit integer pixels outside 0..65535", name=name, mode=mode)
        return arr.astype(np.uint16)
    raise ImageFormatError(f"{name}: pixel mode {mode} is not supported (8/16-bit grey or RGB)", name=name, mode=mode)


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
