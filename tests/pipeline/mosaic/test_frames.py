"""Frames of multi-view points: camera → rover → site, and which pairs can share one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.worker.pipeline.geometry.dem import JPL_TO_ENU, FramePoints
from services.worker.pipeline.mosaic.frames import (
    camera_to_rover_enu,
    common_frame,
    quaternion_matrix,
    rover_frame_name,
    rover_to_site_enu,
)
from shared.errors import InputError, MosaicFrameError


def _yaw(deg: float) -> list[float]:
    half = np.radians(deg) / 2
    return [float(np.cos(half)), 0.0, 0.0, float(np.sin(half))]


def _pair(pid: str, points: np.ndarray, frame: str, **info: object) -> FramePoints:
    n = len(points)
    return FramePoints(pid, points, np.full(n, 0.01), np.zeros((n, 3), np.uint8), np.zeros(3), frame, dict(info))


def test_quaternion_is_scalar_first_and_a_rotation() -> None:
    assert np.allclose(quaternion_matrix([1, 0, 0, 0]), np.eye(3))
    r = quaternion_matrix(_yaw(90.0))
    # JPL axes (x north, y east, z down): a 90° yaw turns the rover's forward (x) to east (y).
    assert np.allclose(r @ [1, 0, 0], [0, 1, 0])
    q = np.array([0.60998, 0.00355556, 0.0310792, -0.791799])  # a real Perseverance attitude, sol 395
    m = quaternion_matrix(q)
    assert np.allclose(m @ m.T, np.eye(3)) and np.linalg.det(m) == pytest.approx(1.0)
    assert (m @ [0, 0, 1])[2] > 0.99  # read scalar-first the rover stands upright (< 8° tilt)
    with pytest.raises(InputError):
        quaternion_matrix([0, 0, 0, 0])


def test_camera_points_reach_the_rover_frame() -> None:
    # A camera 2 m above the rover origin looking straight forward: vision x right = rover y,
    # y down = rover z, z forward = rover x.
    rotation = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    point_cam = np.array([[0.5, 1.0, 10.0]])  # pipeline convention: 0.5 right, 1 up, 10 ahead
    enu = camera_to_rover_enu(point_cam, rotation, np.array([0.0, 0.0, -2.0]))
    assert np.allclose(enu, [[0.5, 10.0, 3.0]])


def test_pairs_of_two_drives_meet_in_the_site_frame() -> None:
    rng = np.random.default_rng(0)
    site_pts = rng.uniform(-5, 5, (50, 3))
    poses = [([10.0, -3.0, -0.5], _yaw(30.0)), ([14.0, 1.0, -0.7], [0.9, 0.05, -0.03, 0.43])]
    pairs = []
    for k, (xyz, att) in enumerate(poses):
        r = quaternion_matrix(att)
        rover_jpl = (site_pts @ JPL_TO_ENU - np.asarray(xyz)) @ r  # inverse of v_site = R v + xyz
        pairs.append(
            _pair(f"p{k}", rover_jpl @ JPL_TO_ENU, rover_frame_name(17, 1000 + k), site=17, drive=1000 + k,
                  rover_xyz=xyz, rover_attitude=att)
        )  # fmt: skip
    out = common_frame(pairs)
    assert {p.frame for p in out} == {"site(17)"}
    for p in out:
        assert np.allclose(p.points, site_pts, atol=1e-9)
    assert np.allclose(out[0].camera_center, rover_to_site_enu(np.zeros((1, 3)), *poses[0])[0])


def test_one_drive_keeps_its_rover_frame() -> None:
    pts = np.zeros((3, 3))
    pairs = [_pair("a", pts, rover_frame_name(17, 1064), site=17), _pair("b", pts, rover_frame_name(17, 1064), site=17)]
    assert [p.frame for p in common_frame(pairs)] == ["rover(site=17,drive=1064)"] * 2


@pytest.mark.parametrize(
    ("infos", "frames"),
    [
        ([{"site": 17, "rover_xyz": [0, 0, 0], "rover_attitude": [1, 0, 0, 0]},
          {"site": 18, "rover_xyz": [0, 0, 0], "rover_attitude": [1, 0, 0, 0]}],
         ["rover(site=17,drive=1)", "rover(site=18,drive=1)"]),
        ([{"site": 17}, {"site": 17}], ["rover(site=17,drive=1)", "rover(site=17,drive=2)"]),
        ([{}, {}], ["camera", "camera"]),
        ([{}, {"site": 17}], ["camera", "rover(site=17,drive=1)"]),
    ],
)  # fmt: skip
def test_pairs_without_a_common_frame_are_refused(infos: list[dict[str, object]], frames: list[str]) -> None:
    pairs = [_pair(str(i), np.zeros((2, 3)), f, **info) for i, (info, f) in enumerate(zip(infos, frames, strict=True))]
    with pytest.raises(MosaicFrameError) as err:
        common_frame(pairs)
    assert err.value.code == "mosaic_frames_incompatible"


def test_frame_points_round_trip_through_npz(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    p = FramePoints(
        "702014201", rng.normal(size=(40, 3)), rng.uniform(0.01, 0.1, 40),
        rng.integers(0, 255, (40, 3), dtype=np.uint8),
        np.array([0.9, 0.3, 1.9]), "rover(site=17,drive=1064)",
        {"site": 17, "drive": "1064", "rover_xyz": [-21.2, -196.4, -6.3], "tolerance_cut": {"kept_fraction": 0.8}},
    )  # fmt: skip
    p.save(tmp_path / "p.npz")
    q = FramePoints.load(tmp_path / "p.npz")
    assert q.pair_id == p.pair_id and q.frame == p.frame and q.info == p.info
    for name in ("points", "sigma", "colors", "camera_center"):
        assert np.array_equal(getattr(q, name), getattr(p, name))
    # A pair read back fuses like the original.
    assert common_frame([q])[0].frame == p.frame
