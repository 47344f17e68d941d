"""Real camera-model fixtures shared by the camera tests: NASA API pages and PDS3 labels."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "nasa"
M2020_PAGE = FIXTURES / "m2020_raw_images_sol0340.json"
MSL_PAGE = FIXTURES / "msl_raw_image_items_sol1431.json"
NAVCAM_LABEL = FIXTURES / "NRB_701384494RAD_F0933408NCAM00200M1_camera.LBL"
HAZCAM_LABEL = FIXTURES / "RLB_701384675RAS_F0933408RHAZ00337M1_camera.LBL"


def m2020_record(index: int = 0) -> dict[str, Any]:
    record: dict[str, Any] = json.loads(M2020_PAGE.read_text())["images"][index]
    return record


def msl_item(index: int = 0) -> dict[str, Any]:
    item: dict[str, Any] = json.loads(MSL_PAGE.read_text())["items"][index]
    return item
