"""Reading camera models: API component lists, PDS3 labels, our JSON, and the loader's detection."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from services.worker.pipeline.camera.model import CAMERA_FRAME
from services.worker.pipeline.camera.parsers import (
    from_api_record,
    load_camera_model,
    parse_component_list,
    parse_pds3_label,
)
from shared.errors import CameraModelError
from tests.pipeline.camera.helpers import NAVCAM_LABEL, m2020_record, msl_item


def test_feature_component_list_parse_and_types() -> None:
    text = m2020_record(0)["camera"]["camera_model_component_list"]
    model = parse_component_list(text, "CAHVORE")
    assert model.kind == "CAHVORE" and model.mtype == 2 and model.linearity == 0.0
    assert model.e is not None and model.e[2] == pytest.approx(-2.9e-08)
    cahv = parse_component_list("(0,0,0);(0,0,1);(500,0,320);(0,500,240)")
    assert cahv.kind == "CAHV" and cahv.o is None


@pytest.mark.parametrize(
    "text",
    [
        "(0,0,0);(0,0,1);(500,0,320)",  # 3 vectors: no model type has 3
        "(0,0,0);(0,0,1);(500,0,320);(0,500,240);(0,0,1);(0,0)",  # a 2-number R
        "(0,0,0);(0,0,1);(500,0,x);(0,500,240)",  # not a number
        "(0,0,0);(0,0,1);(500,0,320);(0,500,240);(0,0,1);(0,0,0);(0,0,0)",  # CAHVORE without scalars
        "(0,0,0);(0,0,2);(500,0,320);(0,500,240)",  # |A| = 2
        "",
    ],
)
def test_exception_bad_component_lists(text: str) -> None:
    with pytest.raises(CameraModelError):
        parse_component_list(text)


def test_exception_cahvore_bad_type() -> None:
    with pytest.raises(CameraModelError, match="model type"):
        parse_component_list("(0,0,0);(0,0,1);(500,0,320);(0,500,240);(0,0,1);(0,0,0);(0,0,0);4.0;0.0")


def test_exception_label_without_model() -> None:
    with pytest.raises(CameraModelError, match="GEOMETRIC_CAMERA_MODEL_PARMS"):
        parse_pds3_label('PDS_VERSION_ID = PDS3\nINSTRUMENT_ID = "NAV_LEFT_B"\nEND\n')


def test_feature_loader_detects_every_source(tmp_path: Path) -> None:
    record = m2020_record(1)
    path = tmp_path / "right_api_record.json"
    path.write_text(json.dumps(record))
    from_record = load_camera_model(path)
    assert from_record.meta["image_id"] == record["imageid"] and (from_record.width, from_record.height) == (1288, 968)
    assert load_camera_model(record).kind == "CAHVORE"
    assert load_camera_model(NAVCAM_LABEL.read_text()).kind == "CAHVOR"
    ours = tmp_path / "model.json"
    ours.write_text(json.dumps(from_record.to_dict()))
    again = load_camera_model(str(ours))
    pts = from_record.c + np.array([[2.0, 0.3, 0.5], [5.0, -1.0, 1.0]])
    assert np.allclose(again.project(pts), from_record.project(pts), atol=1e-9)
    assert load_camera_model(Path("nominal:NAV_RIGHT_B")).approximate  # a CLI Path option
    summary = {"type": "CAHVORE", "component_list": record["camera"]["camera_model_component_list"]}
    assert load_camera_model(summary).mtype == 2
    with pytest.raises(CameraModelError):
        load_camera_model(tmp_path / "missing.json")
    with pytest.raises(CameraModelError):
        load_camera_model({"foo": 1})


def test_feature_msl_record_without_model_is_nominal() -> None:
    item = msl_item(0)
    assert item["camera_model_component_list"] is None
    model = from_api_record(item)
    assert model.approximate and model.meta["nominal"] and model.meta["image_id"] == item["imageid"]
    assert (model.width, model.height) == (1024, 1024)
    # Without mast angles the pointing is unknown: the model lives in a camera frame.
    assert model.frame == CAMERA_FRAME
    thumb = from_api_record(msl_item(2))
    assert (thumb.width, thumb.height) == (64, 64)


def test_feature_record_rover_pose() -> None:
    from services.worker.pipeline.camera.parsers import record_rover_pose

    pose = record_rover_pose(m2020_record())
    assert pose["site"] == 9 and pose["drive"] == "364"
    assert pose["rover_xyz"] == pytest.approx([0.717466, -20.9614, -1.13208])
    assert pose["rover_attitude"] == pytest.approx([0.342374, 0.0459087, 0.0248574, -0.938112])
    # Missing or malformed fields are left out, never guessed.
    assert record_rover_pose({"site": "UNK", "attitude": "(1,2)", "extended": {"xyz": "(a,b,c)"}}) == {}
    assert record_rover_pose({"site": 17, "drive": 1064}) == {"site": 17, "drive": "1064"}
