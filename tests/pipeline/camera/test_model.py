"""CAHV / CAHVOR / CAHVORE camera models: projection, inversion, resizing, JSON form."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from services.worker.pipeline.camera.model import ROVER_NAV_FRAME, CameraModel
from services.worker.pipeline.camera.parsers import from_api_record, load_camera_model
from shared.errors import InputShapeError
from tests.pipeline.camera.helpers import HAZCAM_LABEL, NAVCAM_LABEL, m2020_record


def pixel_grid(model: CameraModel, n: int = 41) -> np.ndarray:
    assert model.width is not None and model.height is not None
    xs, ys = np.meshgrid(np.linspace(0, model.width - 1, n), np.linspace(0, model.height - 1, n))
    return np.stack([xs.ravel(), ys.ravel()], axis=1)


REAL_MODELS = {
    "m2020_navcam_cahvore_fisheye": lambda: from_api_record(m2020_record(0)),
    "msl_navcam_cahvor_label": lambda: load_camera_model(NAVCAM_LABEL),
    "msl_hazcam_cahvore_general_label": lambda: load_camera_model(HAZCAM_LABEL),
}


@pytest.mark.parametrize("name", sorted(REAL_MODELS))
@pytest.mark.parametrize("range_m", [0.3, 2.0, 50.0])
def test_feature_round_trip_real_models(name: str, range_m: float) -> None:
    model = REAL_MODELS[name]()
    pixels = pixel_grid(model)
    origins, directions = model.cast(pixels)
    assert np.allclose(np.linalg.norm(directions, axis=1), 1.0)
    back = model.project(origins + range_m * directions)
    assert np.max(np.abs(back - pixels)) < 1e-6


@pytest.mark.parametrize("name", sorted(REAL_MODELS))
def test_feature_directions_round_trip(name: str) -> None:
    model = REAL_MODELS[name]()
    pixels = pixel_grid(model)
    _, directions = model.cast(pixels)
    assert np.max(np.abs(model.project_directions(directions) - pixels)) < 1e-6


def test_feature_distortion_is_removed_not_ignored() -> None:
    # The fish-eye Hazcam's corners lie tens of pixels from where its linear part puts them.
    model = load_camera_model(HAZCAM_LABEL)
    corner = np.array([[10.0, 10.0]])
    _, distorted_ray = model.cast(corner)
    linear = replace(model, kind="CAHV")
    assert np.linalg.norm(linear.project_directions(distorted_ray) - corner) > 20.0


def test_feature_intrinsics_of_label() -> None:
    model = load_camera_model(NAVCAM_LABEL)
    hs, vs = model.focal_length_px
    hc, vc = model.optical_centre
    # |A×H|, |A×V|, A·H, A·V of the published model.
    assert hs == pytest.approx(1220.31, abs=0.01) and vs == pytest.approx(1219.93, abs=0.01)
    assert hc == pytest.approx(509.40, abs=0.01) and vc == pytest.approx(517.26, abs=0.01)
    k = model.intrinsics
    assert abs(k.skew_rad) < 1e-3
    assert k.h_prime @ model.a == pytest.approx(0.0, abs=1e-5)  # |A| is printed to 6 digits
    assert (model.kind, model.width, model.height, model.frame) == ("CAHVOR", 1024, 1024, ROVER_NAV_FRAME)
    assert model.meta["instrument"] == "NAV_RIGHT_B"


def test_feature_pointing_matches_record_mast_angles() -> None:
    record = m2020_record(0)
    model = from_api_record(record)
    az, el = model.pointing_az_el()
    # A tile of the 2×-binned frame: its axis is the sensor's, which the mast angles describe.
    assert abs(az - float(record["extended"]["mastAz"])) < 1.5
    assert abs(el - float(record["extended"]["mastEl"])) < 1.5


def test_feature_cahvor_equals_gennery_radial_polynomial() -> None:
    # On-axis camera (O = A = +z): the image radius of a point at tan φ = t is
    # f·t·(1 + ρ0 + ρ1 t² + ρ2 t⁴).
    f, r = 800.0, (0.001, 0.02, -0.004)
    model = CameraModel(
        "CAHVOR",
        c=np.zeros(3),
        a=np.array([0.0, 0.0, 1.0]),
        h=np.array([f, 0.0, 320.0]),
        v=np.array([0.0, f, 240.0]),
        o=np.array([0.0, 0.0, 1.0]),
        r=np.array(r),
    )
    t = np.linspace(0.0, 0.6, 13)
    pts = np.stack([t, np.zeros_like(t), np.ones_like(t)], axis=1)
    x = model.project(pts)[:, 0] - 320.0
    assert np.allclose(x, f * t * (1 + r[0] + r[1] * t**2 + r[2] * t**4), atol=1e-9)


def test_feature_cahvore_linearity_types() -> None:
    f = 500.0
    common: dict[str, Any] = dict(
        c=np.zeros(3),
        a=np.array([0.0, 0.0, 1.0]),
        h=np.array([f, 0.0, 400.0]),
        v=np.array([0.0, f, 300.0]),
        o=np.array([0.0, 0.0, 1.0]),
        r=np.zeros(3),
        e=np.zeros(3),
    )
    angle = np.radians([5.0, 20.0, 40.0])
    pts = np.stack([np.sin(angle), np.zeros(3), np.cos(angle)], axis=1)
    perspective = CameraModel("CAHVORE", mtype=1, **common).project(pts)[:, 0] - 400.0
    fisheye = CameraModel("CAHVORE", mtype=2, **common).project(pts)[:, 0] - 400.0
    general = CameraModel("CAHVORE", mtype=3, mparm=0.5, **common).project(pts)[:, 0] - 400.0
    assert np.allclose(perspective, f * np.tan(angle))  # pinhole
    assert np.allclose(fisheye, f * angle)  # equidistant fish-eye
    assert np.allclose(general, f * np.tan(0.5 * angle) / 0.5)  # Gennery's χ = tan(Lθ)/L


def test_feature_moving_pupil_shifts_ray_origins() -> None:
    model = load_camera_model(HAZCAM_LABEL)
    pixels = np.array([[511.5, 511.5], [5.0, 5.0], [1000.0, 600.0]])
    origins, _ = model.cast(pixels)
    assert model.o is not None
    shift = (origins - model.c) @ model.o
    # No shift on the axis, millimetres at the fish-eye's edge (θ/sin θ − 1 grows with angle).
    assert abs(shift[0]) < 1e-5 and 1e-4 < abs(shift[1]) < 1e-2
    assert np.allclose(np.cross(origins - model.c, model.o), 0.0, atol=1e-12)


def test_feature_behind_camera_is_nan() -> None:
    model = load_camera_model(NAVCAM_LABEL)
    behind = model.c - 3.0 * model.a
    assert np.isnan(model.project(behind[None, :])).all()


def test_feature_resized_model_matches_pixel_centres() -> None:
    model = load_camera_model(NAVCAM_LABEL)
    small = model.resized(256, 256)
    pts = model.c + np.array([[1.0, 0.2, 1.5], [1.0, -0.1, 0.8]])
    big, little = model.project(pts), small.project(pts)
    assert np.allclose(little, (big + 0.5) / 4.0 - 0.5, atol=1e-9)
    assert (small.width, small.height) == (256, 256)


def test_exception_shapes() -> None:
    model = load_camera_model(NAVCAM_LABEL)
    with pytest.raises(InputShapeError):
        model.project(np.zeros((4, 2)))
    with pytest.raises(InputShapeError):
        model.cast(np.zeros((4, 3)))


def test_feature_to_dict_is_json() -> None:
    model = load_camera_model(HAZCAM_LABEL)
    data = json.loads(json.dumps(model.to_dict()))
    assert data["type"] == "CAHVORE" and data["mtype"] == 3 and data["mparm"] == pytest.approx(0.37)
    assert data["derived"]["focal_length_px"][0] == pytest.approx(456.44, abs=0.01)
    assert math.isclose(np.linalg.norm(data["O"]), 1.0)
