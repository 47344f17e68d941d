"""Fetch one rover stereo pair by sol and spacecraft clock: records, images, camera models."""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any
from urllib.parse import urlsplit

from services.worker.pipeline.camera.model import CameraModel
from services.worker.pipeline.camera.parsers import from_api_record
from services.worker.sources.apis import INSTRUMENTS, api_for
from services.worker.sources.cache import SourceCache
from services.worker.sources.client import HttpClient
from services.worker.sources.pairing import parse_sclk, select_pair
from services.worker.sources.records import RawImage
from shared.config import Settings
from shared.errors import CameraModelError, CameraModelRequiredError, InputError, SourceMalformedError

MISSIONS = ("msl", "m2020")
CAMERAS = ("navcam", "hazcam_front", "hazcam_rear")
_SUFFIXES = {"PNG": ".png", "JPEG": ".jpg", "TIFF": ".tif"}


@dataclass(frozen=True)
class FetchedPair:
    """A downloaded stereo pair and its camera models.

    Attributes
    ----------
    mission, camera : str
    sol : int
    sclk : str
        The requested spacecraft clock, as given.
    left_path, right_path : Path
        The images in the output directory (``left.png``/``left.jpg`` …).
    left_model, right_model : CameraModel
        From the records, or nominal (``approximate``) when a record carries none.
    left_model_path, right_model_path : Path
        ``left_model.json``/``right_model.json`` (our model JSON).
    left_record, right_record : dict
        The verbatim API records (also written as ``left_record.json``/``right_record.json``).
    ids : dict
        ``left_image_id``, ``right_image_id``, ``left_sclk``, ``right_sclk``.
    approximate_camera_model : bool
        True when either model is nominal.
    """

    mission: str
    camera: str
    sol: int
    sclk: str
    left_path: Path
    right_path: Path
    left_model: CameraModel
    right_model: CameraModel
    left_model_path: Path
    right_model_path: Path
    left_record: dict[str, Any]
    right_record: dict[str, Any]
    ids: dict[str, Any]
    approximate_camera_model: bool


def fetch_stereo_pair(
    mission: str,
    sol: int,
    sclk: str | int | float,
    camera: str = "navcam",
    *,
    settings: Settings,
    out_dir: Path,
) -> FetchedPair:
    """Find, download (through the cache) and describe the stereo pair at ``sol``/``sclk``.

    Parameters
    ----------
    mission : {"msl", "m2020"}
    sol : int
    sclk : str, int or float
        Spacecraft clock of the exposure (the id's integer clock is accepted: records match
        within ``settings.sclk_tolerance_s``).
    camera : {"navcam", "hazcam_front", "hazcam_rear"}
    settings : Settings
        API base URLs, allowed hosts, HTTP policy, cache directory.
    out_dir : Path
        Receives ``left.*``, ``right.*``, ``left_model.json``, ``right_model.json``,
        ``left_record.json``, ``right_record.json`` and ``pair.json``.

    Returns
    -------
    FetchedPair

    Raises
    ------
    SourceError
        Its subclasses name the failure: ``source_unreachable``, ``source_timeout``,
        ``source_malformed``, ``source_not_found``, ``no_stereo_partner``, ``thumbnail_only``,
        ``source_host_not_allowed``.
    """
    if mission not in MISSIONS:
        raise InputError(f"mission must be one of {MISSIONS}, got {mission!r}", mission=mission)
    if camera not in CAMERAS:
        raise InputError(f"camera must be one of {CAMERAS}, got {camera!r}", camera=camera)
    if sol < 0:
        raise InputError(f"sol must be ≥ 0, got {sol}", sol=sol)
    clock = parse_sclk(sclk)
    http = HttpClient(settings)
    api = api_for(mission, http, settings)
    left_names, right_names = INSTRUMENTS[mission][camera]
    lefts = api.images(sol, left_names)
    rights = api.images(sol, right_names)
    left, right = select_pair(lefts, rights, clock, settings.sclk_tolerance_s)

    out_dir.mkdir(parents=True, exist_ok=True)
    cache = SourceCache(settings.source_cache_dir)
    paths = {eye: _download(http, cache, img, out_dir / eye) for eye, img in (("left", left), ("right", right))}
    models = {eye: _model(img) for eye, img in (("left", left), ("right", right))}
    model_paths = {}
    for eye, img in (("left", left), ("right", right)):
        model_paths[eye] = out_dir / f"{eye}_model.json"
        _write_json(model_paths[eye], models[eye].to_dict())
        _write_json(out_dir / f"{eye}_record.json", img.record)
    ids = {
        "left_image_id": left.image_id,
        "right_image_id": right.image_id,
        "left_sclk": left.sclk,
        "right_sclk": right.sclk,
    }
    approximate = models["left"].approximate or models["right"].approximate
    _write_json(
        out_dir / "pair.json",
        {
            "mission": mission,
            "camera": camera,
            "sol": sol,
            "sclk": str(sclk),
            **ids,
            "left_instrument": left.instrument,
            "right_instrument": right.instrument,
            "model_type": models["left"].kind,
            "approximate_camera_model": approximate,
            "credit": "NASA/JPL-Caltech",
        },
    )
    return FetchedPair(
        mission=mission,
        camera=camera,
        sol=sol,
        sclk=str(sclk),
        left_path=paths["left"],
        right_path=paths["right"],
        left_model=models["left"],
        right_model=models["right"],
        left_model_path=model_paths["left"],
        right_model_path=model_paths["right"],
        left_record=left.record,
        right_record=right.record,
        ids=ids,
        approximate_camera_model=approximate,
    )


def _model(image: RawImage) -> CameraModel:
    try:
        return from_api_record(image.record)
    except CameraModelError as exc:
        if not image.record.get("camera_model_component_list") and not (image.record.get("camera") or {}).get(
            "camera_model_component_list"
        ):
            # No model in the record and no nominal one to stand in: nothing puts the pair in a frame.
            raise CameraModelRequiredError(
                f"record {image.image_id} carries no camera model and {image.instrument} has no nominal one",
                image_id=image.image_id,
            ) from None
        raise SourceMalformedError(
            f"record {image.image_id}: camera model unusable ({exc.detail})", image_id=image.image_id
        ) from None


def _suffix(url: str) -> str:
    suffix = PurePosixPath(urlsplit(url).path).suffix.lower()
    return ".jpg" if suffix == ".jpeg" else suffix


def _download(http: HttpClient, cache: SourceCache, image: RawImage, stem: Path) -> Path:
    """Copy ``image`` to ``stem`` + its suffix, from the cache or the network (then cached)."""
    suffix = _suffix(image.url)
    data = cache.get(image, suffix)
    if data is None:
        data = http.get_bytes(image.url)
        fmt = _check_image(data, image)
        suffix = suffix if suffix in _SUFFIXES.values() else _SUFFIXES[fmt]
        cache.put(image, suffix, data)
    path = stem.with_suffix(suffix)
    path.write_bytes(data)
    return path


def _check_image(data: bytes, image: RawImage) -> str:
    """Return the format of a downloaded product after checking it decodes at the record's size."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as im:
            fmt, size = str(im.format), im.size
            im.verify()
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError, Image.DecompressionBombError) as exc:
        raise SourceMalformedError(
            f"{image.image_id}: the download is not a readable image ({exc})", image_id=image.image_id
        ) from None
    if fmt not in _SUFFIXES:
        raise SourceMalformedError(f"{image.image_id}: unexpected image format {fmt}", image_id=image.image_id)
    if image.size is not None and tuple(size) != image.size:
        raise SourceMalformedError(
            f"{image.image_id}: image is {size[0]}x{size[1]}, its record says {image.size[0]}x{image.size[1]}",
            image_id=image.image_id,
        )
    return fmt


def _write_json(path: Path, data: Any) -> None:
    path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
