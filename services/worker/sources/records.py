"""Raw-image API records (MSL items and Mars 2020 feed images) reduced to what pairing needs."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

from services.worker.pipeline.camera.parsers import record_image_size
from shared.errors import CameraModelError, SourceMalformedError

#: Preference among non-thumbnail products: whole frames first, then averaged, then cut-outs.
SAMPLE_RANK = {"full": 0, "downsampled": 1, "subframe": 2}
#: OPGS id position 18 (MSL) names the sample type: F full, D downsampled, S subframe, T thumbnail.
_MSL_SAMPLE_LETTER = {"F": "full", "D": "downsampled", "S": "subframe", "T": "thumbnail"}
_SAFE_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,199}$")


@dataclass(frozen=True)
class RawImage:
    """One image product as the raw-image API describes it.

    Attributes
    ----------
    mission : {"msl", "m2020"}
    image_id : str
        Product id (e.g. ``NLB_524534514EDR_F0562034NCAM00280M_``); safe as a file name.
    instrument : str
        API instrument name (``NAV_LEFT_B``, ``NAVCAM_LEFT``…).
    sol : int
    sclk : float
        Spacecraft clock of the exposure, seconds.
    sample_type : str
        ``full``, ``downsampled``, ``subframe``, ``thumbnail`` (or the API's own word).
    url : str
        Full-resolution product URL.
    size : (int, int) or None
        (width, height) the record declares, pixels.
    subframe : tuple of float or None
        ``subframe_rect`` (x0, y0, w, h) in full-sensor pixels, 1-based.
    record : dict
        The verbatim record.
    """

    mission: str
    image_id: str
    instrument: str
    sol: int
    sclk: float
    sample_type: str
    url: str
    size: tuple[int, int] | None
    subframe: tuple[float, ...] | None
    record: dict[str, Any]

    @property
    def is_thumbnail(self) -> bool:
        """True for thumbnail products (too small to reconstruct from)."""
        return self.sample_type == "thumbnail"

    @property
    def side(self) -> str:
        """Camera string (``A``/``B``) from the instrument name, '' when it has none."""
        m = re.search(r"_([AB])$", self.instrument)
        return m.group(1) if m else ""

    @property
    def preference(self) -> tuple[int, int, str]:
        """Sort key: full frames first, then more pixels, then id."""
        area = self.size[0] * self.size[1] if self.size else 0
        return (SAMPLE_RANK.get(self.sample_type, 3), -area, self.image_id)


def _require(record: dict[str, Any], key: str, where: str) -> Any:
    value = record.get(key)
    if value is None or value == "":
        raise SourceMalformedError(f"{where} record lacks {key!r}", key=key, image_id=record.get("imageid"))
    return value


def _safe_id(image_id: Any) -> str:
    if not isinstance(image_id, str) or not _SAFE_ID.match(image_id):
        raise SourceMalformedError(f"image id {image_id!r} is not a product id", image_id=str(image_id))
    return image_id


def _size_and_subframe(record: dict[str, Any], subframe_text: Any) -> tuple[tuple[int, int] | None, Any]:
    try:
        size = record_image_size(record)
    except CameraModelError as exc:
        raise SourceMalformedError(f"record {record.get('imageid')!r}: {exc.detail}") from None
    subframe = None
    if isinstance(subframe_text, str):
        nums = re.findall(r"[-+]?\d*\.?\d+", subframe_text)
        subframe = tuple(float(n) for n in nums) if len(nums) == 4 else None
    return size, subframe


def _number(value: Any, what: str, image_id: str) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise SourceMalformedError(
            f"record {image_id!r}: {what} {value!r} is not a number", image_id=image_id
        ) from None


def parse_msl_item(item: Any) -> RawImage:
    """Read one item of MSL's ``/api/v1/raw_image_items/`` page."""
    if not isinstance(item, dict):
        raise SourceMalformedError("MSL page item is not an object")
    image_id = _safe_id(_require(item, "imageid", "MSL"))
    ext_value = item.get("extended")
    ext: dict[str, Any] = ext_value if isinstance(ext_value, dict) else {}
    sample = str(ext.get("sample_type") or "").lower()
    if item.get("is_thumbnail") is True:
        sample = "thumbnail"
    if not sample and len(image_id) > 17:
        sample = _MSL_SAMPLE_LETTER.get(image_id[17], "")
    url = item.get("https_url") or _require(item, "url", "MSL")
    size, subframe = _size_and_subframe(item, item.get("subframe_rect"))
    return RawImage(
        mission="msl",
        image_id=image_id,
        instrument=str(_require(item, "instrument", "MSL")),
        sol=int(_number(_require(item, "sol", "MSL"), "sol", image_id)),
        sclk=_number(_require(item, "spacecraft_clock", "MSL"), "spacecraft_clock", image_id),
        sample_type=sample or "full",
        url=str(url),
        size=size,
        subframe=subframe,
        record=item,
    )


def parse_m2020_image(record: Any) -> RawImage:
    """Read one element of the Mars 2020 feed's ``images``."""
    if not isinstance(record, dict):
        raise SourceMalformedError("Mars 2020 feed image is not an object")
    image_id = _safe_id(_require(record, "imageid", "Mars 2020"))
    camera = record.get("camera")
    ext = record.get("extended")
    files = record.get("image_files")
    if not isinstance(camera, dict) or not isinstance(ext, dict) or not isinstance(files, dict):
        raise SourceMalformedError(
            f"Mars 2020 record {image_id!r} lacks camera/extended/image_files", image_id=image_id
        )
    size, subframe = _size_and_subframe(record, ext.get("subframeRect"))
    return RawImage(
        mission="m2020",
        image_id=image_id,
        instrument=str(_require(camera, "instrument", "Mars 2020 camera")),
        sol=int(_number(_require(record, "sol", "Mars 2020"), "sol", image_id)),
        sclk=_number(_require(ext, "sclk", "Mars 2020 extended"), "sclk", image_id),
        sample_type=str(record.get("sample_type") or "full").lower(),
        url=str(_require(files, "full_res", "Mars 2020 image_files")),
        size=size,
        subframe=subframe,
        record=record,
    )
