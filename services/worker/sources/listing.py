"""Every stereo pair a camera took on a sol, and those taken at one rover position (site/drive).

Resolves a multi-pair request's ``all_at_position``: the raw-image listing of both eyes on the
sol (the same queries :func:`~services.worker.sources.fetch.fetch_stereo_pair` makes), grouped
into exposures by spacecraft clock and paired with the same rules (:func:`select_pair`), then
kept where the records' ``site``/``drive`` equal the anchor pair's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from services.worker.sources.apis import INSTRUMENTS, api_for
from services.worker.sources.client import HttpClient
from services.worker.sources.pairing import parse_sclk, select_pair
from services.worker.sources.records import RawImage
from shared.config import Settings
from shared.errors import RoverPositionAmbiguousError, SourceError, SourceNotFoundError


@dataclass(frozen=True)
class ListedPair:
    """One stereo exposure of the listing.

    Attributes
    ----------
    sclk : str
        The left product's spacecraft clock, seconds (3 decimals): a valid ``RoverSource.sclk``.
    position : (int, int) or None
        The rover's (site, drive) from the records; None when a record names none.
    left_id, right_id : str
        Product ids of the two eyes.
    """

    sclk: str
    position: tuple[int, int] | None
    left_id: str
    right_id: str


def _position(record: dict[str, Any]) -> tuple[int, int] | None:
    try:
        return int(str(record["site"])), int(str(record["drive"]))
    except (KeyError, TypeError, ValueError):
        return None


def list_stereo_pairs(mission: str, sol: int, camera: str, *, settings: Settings) -> list[ListedPair]:
    """Return every stereo pair of ``camera`` on ``sol``, ordered by clock.

    Raises
    ------
    SourceError
        The archive could not be listed (its subclass says why), or it holds no pair that sol.
    """
    http = HttpClient(settings)
    api = api_for(mission, http, settings)
    left_names, right_names = INSTRUMENTS[mission][camera]
    lefts: list[RawImage] = api.images(sol, left_names)
    rights: list[RawImage] = api.images(sol, right_names)
    tolerance = settings.sclk_tolerance_s
    pairs: dict[str, ListedPair] = {}
    clocks = sorted({img.sclk for img in lefts if not img.is_thumbnail})
    for clock in clocks:
        try:
            left, right = select_pair(lefts, rights, clock, tolerance)
        except SourceError:
            continue  # a left eye alone, or thumbnails only: no pair at this clock
        pairs.setdefault(
            left.image_id, ListedPair(f"{left.sclk:.3f}", _position(left.record), left.image_id, right.image_id)
        )
    if not pairs:
        raise SourceNotFoundError(f"no {camera} stereo pair on sol {sol}", sol=sol, camera=camera)
    return sorted(pairs.values(), key=lambda p: float(p.sclk))


def pairs_at_position(pairs: list[ListedPair], anchor_sclk: str | None, tolerance_s: float) -> list[ListedPair]:
    """Keep the pairs taken where the rover stood for the pair at ``anchor_sclk`` (None: the sol's one position).

    Raises
    ------
    SourceNotFoundError
        No listed pair at the anchor clock.
    RoverPositionAmbiguousError
        No anchor, and the rover stood at several positions that sol (each is named).
    """
    if anchor_sclk is not None:
        clock = parse_sclk(anchor_sclk)
        anchors = [p for p in pairs if abs(float(p.sclk) - clock) <= tolerance_s]
        if not anchors:
            raise SourceNotFoundError(f"no stereo pair at sclk {anchor_sclk} on this sol", sclk=anchor_sclk)
        position = anchors[0].position
    else:
        positions = sorted({p.position for p in pairs if p.position is not None})
        if len(positions) > 1:
            named = ", ".join(f"site {s} drive {d}" for s, d in positions)
            raise RoverPositionAmbiguousError(
                f"the rover stood at {len(positions)} positions that sol ({named}): name a pair's `sclk`",
                positions=[list(p) for p in positions],
            )
        position = positions[0] if positions else None
    if position is None:
        # Without a position in the records only the anchor pair is known to be there.
        if anchor_sclk is None:
            return []
        return [p for p in pairs if abs(float(p.sclk) - parse_sclk(anchor_sclk)) <= tolerance_s]
    return [p for p in pairs if p.position == position]
