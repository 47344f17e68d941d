"""``GET /v1/limits`` reports this deployment's settings and the shared schemas, nothing copied."""

from __future__ import annotations

import re

import pytest
from annotated_types import Ge, Gt, Le

from shared.schemas import IMAGE_KINDS, JOB_STAGES, Calibration, JobOptions, RoverSource
from tests.api.conftest import make_client


def _bounds(model, name):
    found = {}
    for meta in model.model_fields[name].metadata:
        for kind, attr, key in ((Ge, "ge", "minimum"), (Le, "le", "maximum"), (Gt, "gt", "exclusive_minimum")):
            if isinstance(meta, kind):
                found[key] = float(getattr(meta, attr))
    return found


def test_upload_limits_are_the_settings(client, settings):
    upload = client.get("/v1/limits").json()["upload"]
    assert upload == {
        "max_upload_bytes": settings.max_upload_bytes,
        "max_image_pixels": settings.max_image_pixels,
        "max_work_pixels": settings.max_work_pixels,
        "max_calibration_bytes": settings.max_calibration_bytes,
        "max_json_body_bytes": settings.max_json_body_bytes,
        "image_media_types": IMAGE_KINDS,
        "max_request_bytes": settings.max_request_bytes,
        "max_camera_model_bytes": settings.max_camera_model_bytes,
    }
    # The fixture narrows the defaults: the numbers come from the settings, not from constants.
    assert upload["max_upload_bytes"] == 400_000 and upload["max_image_pixels"] == 1_000_000


def test_pair_limits_are_the_settings(client, settings):
    limits = client.get("/v1/limits").json()
    assert limits["pairs"] == {"max_pairs_per_job": settings.max_pairs_per_job}
    fields = limits["rover_pairs_source"]
    assert {"sclks", "all_at_position", "sclk", "mission", "sol", "camera"} <= set(fields)
    assert fields["all_at_position"]["default"] is False


def test_option_bounds_and_defaults_are_job_options(client):
    options = client.get("/v1/limits").json()["options"]
    assert set(options) == set(JobOptions.model_fields)
    defaults = JobOptions().model_dump(mode="json")
    for name, limits in options.items():
        assert limits["default"] == defaults[name], name
        assert limits["required"] is False and limits["description"], name
        for key, value in _bounds(JobOptions, name).items():
            assert limits[key] == value, (name, key)
        enum = getattr(JobOptions.model_fields[name].annotation, "__members__", None)
        if enum is not None:
            assert limits["choices"] == [m.value for m in enum.values()], name
    assert options["formats"]["types"] == ["array"] and options["formats"]["min_items"] == 1
    assert options["formats"]["choices"] == ["stl", "obj", "3mf"]
    assert options["max_disparity"]["nullable"] is True and options["max_disparity"]["types"] == ["integer"]


def test_calibration_keys_and_rover_fields_come_from_their_models(client):
    body = client.get("/v1/limits").json()
    calib = body["calibration"]
    required = {name for name, f in Calibration.model_fields.items() if f.is_required()}
    assert {name for name, f in calib.items() if f["required"]} == required
    assert set(calib) == set(Calibration.model_fields)
    positive = {name for name in calib if "exclusive_minimum" in _bounds(Calibration, name)}
    assert {name for name, f in calib.items() if f["exclusive_minimum"] == 0} == positive
    assert {"fx", "fy", "baseline_m", "width", "height"} <= positive

    rover = body["rover_source"]
    assert set(rover) == set(RoverSource.model_fields)
    assert (rover["sol"]["minimum"], rover["sol"]["maximum"]) == (0, 20_000)
    sclk = re.compile(rover["sclk"]["pattern"])
    assert sclk.match("0398373245.5") and not sclk.match("12ab")
    assert set(rover["sclk"]["types"]) == {"string", "integer"}
    assert rover["camera"]["default"] == "navcam" and rover["mission"]["required"] is True


def test_stages_are_the_shared_list(client):
    assert client.get("/v1/limits").json()["stages"] == list(JOB_STAGES)


@pytest.mark.parametrize("keys", [[], ["k1"]])
def test_limits_need_no_key_and_say_whether_jobs_do(settings, services, keys):
    keyed = settings.model_copy(update={"api_keys": keys})
    services.settings = keyed
    with make_client(keyed, services) as c:
        resp = c.get("/v1/limits")
        assert resp.status_code == 200 and resp.json()["api_key_required"] is bool(keys)
