"""The worker layer's half of a job (services/worker/prepare.py): decoding uploads, limits, configuration."""

from __future__ import annotations

import io
import json
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from services.worker import prepare
from services.worker.prepare import load_calibration, load_image
from shared.config import Settings
from shared.errors import (
    CalibrationError,
    ImageFormatError,
    ImageTooLargeError,
    InvalidWeightsError,
    MissingWeightsError,
)
from shared.schemas import JobOptions, StereoMethod


def _png(path: Path, h: int, w: int) -> Path:
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (h, w), np.uint8)).save(path)
    return path


def test_load_pair_refuses_what_the_settings_refuse(tmp_path: Path) -> None:
    left, right = _png(tmp_path / "l.png", 40, 50), _png(tmp_path / "r.png", 40, 50)
    job = prepare.load_pair(left, right, None, Settings(_env_file=None, max_image_pixels=2000))
    assert job.left.shape == (40, 50) and job.calibration is None and job.camera_models is None
    with pytest.raises(ImageTooLargeError):
        prepare.load_pair(left, right, None, Settings(_env_file=None, max_image_pixels=1999))


def test_run_context_carries_the_deployment_limits_and_learned_configuration(tmp_path: Path) -> None:
    from services.worker import weights

    ckpt, other = tmp_path / "a.pth", tmp_path / "b.pth"
    ckpt.write_bytes(b"a")
    other.write_bytes(b"b")
    settings = Settings(_env_file=None, max_work_pixels=999, device="cpu", raft_weights=str(ckpt), weights_dir=tmp_path)
    ctx = prepare.run_context(settings, JobOptions(stereo="raft-realtime"), tmp_path / "out")
    assert ctx.max_work_pixels == 999 and ctx.options == JobOptions(stereo="raft-realtime")
    assert (ctx.learned.device, ctx.learned.raft_weights, ctx.learned.psmnet_weights) == ("cpu", ckpt, None)
    assert ctx.learned.models is weights.MODELS  # one network cache per worker process
    assert prepare.learned_config(settings, StereoMethod.raft, raft_weights=str(other)).raft_weights == other


def test_only_the_jobs_method_has_its_weights_resolved(tmp_path: Path) -> None:
    # An unreachable URL and no PSMNet file: a job that runs neither needs neither.
    settings = Settings(_env_file=None, raft_weights="http://127.0.0.1:9/absent.pth", weights_dir=tmp_path / "w")
    for method in (StereoMethod.sgbm, StereoMethod.sgbm_refined, StereoMethod.mccnn, None):
        config = prepare.learned_config(settings, method)
        assert config.raft_weights is None and config.psmnet_weights is None
        # A network cache only where a network runs (MC-CNN's weights ship in its wheel).
        assert (config.models is not None) == (method is StereoMethod.mccnn)
    assert prepare.run_context(settings, JobOptions(), tmp_path / "out").learned.raft_weights is None
    assert not (tmp_path / "w").exists()  # nothing downloaded


@pytest.mark.parametrize(
    ("method", "code"),
    [("raft", "raft_weights_missing"), ("raft-realtime", "raft_weights_missing"), ("psmnet", "extras_missing")],
)
def test_exception_a_learned_job_without_its_weights_fails_before_it_runs(
    tmp_path: Path, method: str, code: str
) -> None:
    settings = Settings(_env_file=None, raft_weights=None, weights_dir=tmp_path)
    with pytest.raises(MissingWeightsError) as err:
        prepare.run_context(settings, JobOptions(stereo=method), tmp_path / "out")
    assert err.value.code == code and err.value.detail


def test_exception_a_learned_job_with_bad_weights(tmp_path: Path) -> None:
    ckpt = tmp_path / "a.pth"
    ckpt.write_bytes(b"a")
    settings = Settings(_env_file=None, raft_weights=str(ckpt), raft_weights_sha256="0" * 64, weights_dir=tmp_path)
    with pytest.raises(InvalidWeightsError) as err:
        prepare.run_context(settings, JobOptions(stereo="raft"), tmp_path / "out")
    assert err.value.code == "invalid_weights"


def test_raw_pairs_carry_where_the_rover_stood(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from services.worker import sources
    from services.worker.sources.fetch import FetchedPair
    from shared.schemas import RoverSource
    from tests.pipeline.camera.helpers import m2020_record

    record = m2020_record()
    left, right = _png(tmp_path / "l.png", 40, 50), _png(tmp_path / "r.png", 40, 50)
    (tmp_path / "rec.json").write_text(json.dumps(record))
    pose = {"site": 9, "drive": "364", "rover_xyz": [0.717466, -20.9614, -1.13208],
            "rover_attitude": [0.342374, 0.0459087, 0.0248574, -0.938112]}  # fmt: skip
    assert prepare.rover_pose_from_file(tmp_path / "rec.json") == pose
    assert prepare.rover_pose_from_file(left) == {}  # not a record: no pose, no error
    raw = prepare.load_raw_pair(left, right, tmp_path / "rec.json", tmp_path / "rec.json", Settings(_env_file=None))
    assert raw.source == pose and raw.camera_models is not None

    from services.worker.pipeline.camera.parsers import from_api_record

    model = from_api_record(record)
    fetched = FetchedPair(
        "m2020", "navcam", 340, "697121914", left, right, model, model, left, right, record, record,
        {"left_image_id": "L", "right_image_id": "R"}, False,
    )  # fmt: skip
    monkeypatch.setattr(sources, "fetch_stereo_pair", lambda *a, **k: fetched)
    source = RoverSource(mission="m2020", sol=340, sclk="697121914", camera="navcam")
    job = prepare.fetch_rover_pair(source, Settings(_env_file=None), tmp_path)
    assert job.source is not None and {k: job.source[k] for k in pose} == pose
    assert job.source["sclk"] == "697121914" and job.source["left_image_id"] == "L"


# --- decoding uploads -----------------------------------------------------------------------


LIMIT = 16_000_000


def _rng_image(shape: tuple[int, ...], dtype: type = np.uint8, seed: int = 0) -> np.ndarray:
    top = np.iinfo(dtype).max
    return np.random.default_rng(seed).integers(0, top + 1, size=shape, dtype=np.int64).astype(dtype)


def _pil_bytes(img: Image.Image, fmt: str, **kw: object) -> bytes:
    buf = io.BytesIO()
    img.save(buf, format=fmt, **kw)
    return buf.getvalue()


def _cv_bytes(arr: np.ndarray, ext: str) -> bytes:
    ok, buf = cv2.imencode(ext, arr)
    assert ok
    return buf.tobytes()


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def _png_header_only(width: int, height: int) -> bytes:
    """A valid PNG header declaring ``width`` × ``height`` grey, but only 1 kB of pixel data."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    idat = zlib.compress(bytes(1024))
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", idat) + _chunk(b"IEND", b"")


# --- load_image: formats and bit depths ------------------------------------------------------


@pytest.mark.parametrize("fmt", ["PNG", "TIFF"])
def test_load_image_lossless_8bit_grey_and_rgb(fmt: str) -> None:
    grey = _rng_image((12, 17))
    rgb = _rng_image((12, 17, 3), seed=1)
    got_grey = load_image(_pil_bytes(Image.fromarray(grey), fmt), name="g", max_pixels=LIMIT)
    got_rgb = load_image(_pil_bytes(Image.fromarray(rgb), fmt), name="c", max_pixels=LIMIT)
    assert got_grey.dtype == np.uint8 and np.array_equal(got_grey, grey)
    assert got_rgb.dtype == np.uint8 and np.array_equal(got_rgb, rgb)


@pytest.mark.parametrize("ext", [".png", ".tiff"])
def test_load_image_16bit_grey_and_rgb_keep_their_depth(ext: str) -> None:
    grey = _rng_image((9, 11), np.uint16)
    rgb = _rng_image((9, 11, 3), np.uint16, seed=2)
    got_grey = load_image(_cv_bytes(grey, ext), name="g16", max_pixels=LIMIT)
    # OpenCV encodes BGR; load_image must hand back RGB at full depth.
    got_rgb = load_image(_cv_bytes(rgb[:, :, ::-1], ext), name="c16", max_pixels=LIMIT)
    assert got_grey.dtype == np.uint16 and np.array_equal(got_grey, grey)
    assert got_rgb.dtype == np.uint16 and got_rgb.shape == (9, 11, 3) and np.array_equal(got_rgb, rgb)


def test_load_image_palette_rgba_and_la_become_rgb_or_grey() -> None:
    rgb = _rng_image((10, 10, 3))
    palette = Image.fromarray(rgb).quantize(colors=16)
    got = load_image(_pil_bytes(palette, "PNG"), name="p", max_pixels=LIMIT)
    assert got.shape == (10, 10, 3) and np.array_equal(got, np.asarray(palette.convert("RGB")))
    rgba = np.dstack([rgb, np.full((10, 10), 7, np.uint8)])
    got = load_image(_pil_bytes(Image.fromarray(rgba), "PNG"), name="a", max_pixels=LIMIT)
    assert np.array_equal(got, rgb)
    la = Image.fromarray(rgb[:, :, 0]).convert("LA")
    got = load_image(_pil_bytes(la, "PNG"), name="la", max_pixels=LIMIT)
    assert got.shape == (10, 10) and np.array_equal(got, rgb[:, :, 0])


def test_load_image_jpeg_grey_and_rgb_close_to_source() -> None:
    smooth = cv2.GaussianBlur(_rng_image((64, 64, 3)), (0, 0), 3)
    got = load_image(_pil_bytes(Image.fromarray(smooth), "JPEG", quality=95), name="j", max_pixels=LIMIT)
    assert got.shape == (64, 64, 3) and got.dtype == np.uint8
    assert np.abs(got.astype(int) - smooth).mean() < 3
    got = load_image(_pil_bytes(Image.fromarray(smooth[:, :, 1]), "JPEG", quality=95), name="j", max_pixels=LIMIT)
    assert got.shape == (64, 64)


def test_load_image_reads_paths(tmp_path: Path) -> None:
    img = _rng_image((5, 6))
    path = tmp_path / "x.png"
    Image.fromarray(img).save(path)
    assert np.array_equal(load_image(path, name="x", max_pixels=LIMIT), img)
    assert np.array_equal(load_image(str(path), name="x", max_pixels=LIMIT), img)


# --- load_image: refusals --------------------------------------------------------------------


def test_declared_size_over_limit_is_refused_before_decoding() -> None:
    # The file holds no pixel data at all: decoding would fail as corrupt, so an
    # ImageTooLargeError proves the header alone was judged.
    data = _png_header_only(5000, 4000)
    with pytest.raises(ImageTooLargeError) as err:
        load_image(data, name="huge.png", max_pixels=LIMIT)
    assert "huge.png" in err.value.detail and err.value.fields["width"] == 5000
    with pytest.raises(ImageFormatError):
        load_image(data, name="huge.png", max_pixels=10**9)


def test_decompression_bomb_is_too_large_even_under_a_generous_limit() -> None:
    with pytest.raises(ImageTooLargeError):
        load_image(_png_header_only(100_000, 100_000), name="bomb.png", max_pixels=10**12)


@pytest.mark.parametrize("fmt", ["PNG", "JPEG", "TIFF"])
def test_truncated_image_names_the_file(fmt: str) -> None:
    data = _pil_bytes(Image.fromarray(_rng_image((80, 80, 3))), fmt)
    with pytest.raises(ImageFormatError) as err:
        load_image(data[: len(data) // 2], name="cut." + fmt.lower(), max_pixels=LIMIT)
    assert "cut." + fmt.lower() in err.value.detail


@pytest.mark.parametrize("payload", [b"", b"not an image at all", bytes(range(256)) * 4])
def test_non_image_bytes(payload: bytes) -> None:
    with pytest.raises(ImageFormatError, match="junk.bin"):
        load_image(payload, name="junk.bin", max_pixels=LIMIT)


def test_unaccepted_format_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ImageFormatError, match="GIF"):
        load_image(_pil_bytes(Image.fromarray(_rng_image((8, 8))), "GIF"), name="a.gif", max_pixels=LIMIT)
    with pytest.raises(ImageFormatError, match="nope.png"):
        load_image(tmp_path / "nope.png", name="nope.png", max_pixels=LIMIT)


# --- load_calibration ------------------------------------------------------------------------

GOOD = {"fx": 500.0, "fy": 500.0, "cx": 320.0, "cy": 240.0, "baseline_m": 0.2, "width": 640, "height": 480}


def test_load_calibration_from_every_source(tmp_path: Path) -> None:
    path = tmp_path / "c.json"
    path.write_text(json.dumps({**GOOD, "ndisp": 73, "doffs": 12.5}))
    for source in (GOOD, json.dumps(GOOD), json.dumps(GOOD).encode(), path, str(path)):
        calib = load_calibration(source)
        assert calib.fx == 500.0 and calib.width == 640
    assert load_calibration(path).ndisp == 73 and load_calibration(path).doffs == 12.5


def test_negative_baseline_is_named() -> None:
    with pytest.raises(CalibrationError, match="baseline_m"):
        load_calibration({**GOOD, "baseline_m": -0.2})


def test_missing_keys_are_all_named() -> None:
    partial = {k: v for k, v in GOOD.items() if k not in ("fx", "height")}
    with pytest.raises(CalibrationError) as err:
        load_calibration(partial)
    assert "fx" in err.value.detail and "height" in err.value.detail


def test_nan_in_json_is_refused() -> None:
    text = json.dumps(GOOD).replace('500.0, "fy"', 'NaN, "fy"')
    assert "NaN" in text
    with pytest.raises(CalibrationError, match="fx"):
        load_calibration(text)


@pytest.mark.parametrize("raw", [b"{not json", b"\xff\xfe\x00garbage", b"[1, 2, 3]"])
def test_invalid_json_utf8_or_shape(raw: bytes) -> None:
    with pytest.raises(CalibrationError):
        load_calibration(raw)


def test_missing_calibration_file(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match="absent.json"):
        load_calibration(tmp_path / "absent.json")
