"""Stereo pairs as the benchmarks use them: rover pairs from the shared data, or synthetic stand-ins.

Owns :class:`Pair`, the pair lists (:func:`rover_pairs`, :func:`subset`, always covering
:data:`EXAMPLE_PAIR`; :func:`synthetic_pairs`), raw decoding, the study's unrectified input
(:func:`study_raw_pair`) and our rectified working pair at :data:`WORK_WIDTH`
(:func:`rectified_pair`, cached under ``out/bench-cache``).
"""

from __future__ import annotations

import hashlib
import json
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common.paths import CACHE_DIR, SHARED_DATA
from services.worker.pipeline.jsonio import to_jsonable
from services.worker.pipeline.params import DEFAULT_PARAMS
from shared.schemas import STUDY_CALIBRATION, Calibration

__all__ = [
    "EXAMPLE_PAIR",
    "WORK_WIDTH",
    "Pair",
    "RectifiedWork",
    "data_folder",
    "load_raw",
    "rectified_pair",
    "rover_pairs",
    "spread",
    "study_raw_pair",
    "subset",
    "synthetic_pairs",
]

#: The pair the report's Mars figures show: a Mars 2020 pair whose near ground (≈ 3–10 m) fills
#: the lower half of the frame, so both the study's and the calibrated clouds have terrain.
EXAMPLE_PAIR = "m20_ncam_sol0395_sclk0702014384_t01"
#: Working width of every Mars comparison: the study's 640 px, so "after rectification" differs
#: from "before" only by the geometry, not by resolution.
WORK_WIDTH = 640


@dataclass(frozen=True)
class Pair:
    """A stereo pair as the benchmarks use it.

    Attributes
    ----------
    name : str
        Pair folder name, or ``synthetic-<seed>``.
    kind : {"rover", "synthetic"}
    folder : Path or None
        The rover pair's folder (left/right images, records, metadata).
    scene : SyntheticScene or None
        The synthetic scene (rectified by construction, with its truth).
    """

    name: str
    kind: str
    folder: Path | None = None
    scene: Any = None


def data_folder(arg: Path | None, name: str) -> Path | None:
    """Resolve a data folder: ``arg`` or ``../shared/data/<name>``; None (with a note) when absent."""
    folder = arg if arg is not None else SHARED_DATA / name
    if folder.is_dir():
        return folder
    print(f"{folder} not found: using the self-contained fallback", file=sys.stderr)
    return None


def rover_pairs(folder: Path, names: Iterable[str] | None = None, limit: int | None = None) -> list[Pair]:
    """List the rover pairs of a data folder (every sub-folder not starting with ``_``).

    Parameters
    ----------
    folder : Path
    names : iterable of str, optional
        Keep only these pair names.
    limit : int, optional
        Keep this many, evenly spread over the sorted list (sols early to late).
    """
    dirs = sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith("_"))
    if names:
        wanted = set(names)
        dirs = [d for d in dirs if d.name in wanted]
    return subset([Pair(d.name, "rover", folder=d) for d in dirs], limit)


def spread(items: Sequence[Any], limit: int | None) -> list[Any]:
    """Return ``limit`` items evenly spaced over ``items`` (all when None or enough)."""
    if limit is None or limit >= len(items):
        return list(items)
    if limit <= 0:
        return []
    index = np.unique(np.round(np.linspace(0, len(items) - 1, limit)).astype(int))
    return [items[i] for i in index]


def subset(pairs: Sequence[Pair], limit: int | None) -> list[Pair]:
    """``limit`` pairs spread over the sols, always including :data:`EXAMPLE_PAIR` when present.

    The report's figures show the example pair, so every reduced run (quick, learned) covers it.
    """
    if limit is None or limit >= len(pairs):
        return list(pairs)
    example = [p for p in pairs if p.name == EXAMPLE_PAIR][:1]
    others = [p for p in pairs if p.name != EXAMPLE_PAIR]
    chosen = example + spread(others, limit - len(example))
    return sorted(chosen, key=lambda p: p.name)


def synthetic_pairs(count: int, width: int = 512) -> list[Pair]:
    """Synthetic Navcam-like scenes standing in for rover pairs when no data folder exists.

    Parameters
    ----------
    count : int
        Number of scenes (seeds 0..count-1).
    width : int
        Square image size, pixels (the Navcam rig's 1024 × 1024 rescaled: faster to render).
    """
    from services.worker.pipeline import synth

    calib = synth.NAVCAM_CALIBRATION.rescaled(width, width)
    return [
        Pair(f"synthetic-{s}", "synthetic", scene=synth.make_scene(s, rig="navcam", calib=calib)) for s in range(count)
    ]


def load_raw(pair: Pair) -> tuple[np.ndarray, np.ndarray]:
    """Decode a pair's raw frames (as the rover delivered them; synthetic: the rendered pair)."""
    if pair.scene is not None:
        return pair.scene.left, pair.scene.right
    from benchmarks.rectification import _find
    from services.worker.prepare import load_image

    assert pair.folder is not None
    limit = 40_000_000
    left = load_image(_find(pair.folder, "left"), name=f"{pair.name}/left", max_pixels=limit)
    right = load_image(_find(pair.folder, "right"), name=f"{pair.name}/right", max_pixels=limit)
    return left, right


def study_raw_pair(pair: Pair) -> tuple[np.ndarray, np.ndarray, Calibration]:
    """The study's input: grey frames resized to 640 × 480, unrectified, its fixed calibration.

    Returns
    -------
    left, right : (480, 640) float32
        Grey levels in [0, 1] (``cv2.resize`` with its default bilinear kernel, as the study).
    calib : Calibration
        ``STUDY_CALIBRATION`` (fx = 452.67 px, baseline 0.2432 m) for every pair.
    """
    import cv2

    from services.worker.pipeline.geometry.image import to_grey

    left, right = load_raw(pair)
    size = (STUDY_CALIBRATION.width, STUDY_CALIBRATION.height)
    grey = [np.asarray(cv2.resize(to_grey(img), size), dtype=np.float32) for img in (left, right)]
    return grey[0], grey[1], STUDY_CALIBRATION


@dataclass(frozen=True)
class RectifiedWork:
    """A rectified pair at the benchmark's working width.

    Attributes
    ----------
    left, right : (h, w) float32
        Grey levels in [0, 1]; 0 where the raw frames saw nothing.
    calib : Calibration
        Rectified calibration at (w, h).
    info : dict
        ``model`` (CAHVORE, CAHVOR (nominal), synthetic), ``approximate``, the rectified
        ``median_abs_dy_px``, ``full_size``, ``up`` (print frame up in camera coordinates or None).
    """

    left: np.ndarray
    right: np.ndarray
    calib: Calibration
    info: dict[str, Any]


def rectified_pair(pair: Pair, width: int = WORK_WIDTH) -> RectifiedWork:
    """Rectify a pair with its own camera models (nominal for MSL), then shrink it to ``width``.

    The full-resolution rectification is cached under ``out/bench-cache`` (keyed by the pair
    and the rectification parameters); a synthetic scene is rectified by construction.

    Parameters
    ----------
    pair : Pair
    width : int
        Working width, pixels (the height follows the aspect ratio).

    Returns
    -------
    RectifiedWork
    """
    import cv2

    from services.worker.pipeline.geometry.image import to_grey

    if pair.scene is not None:
        scene = pair.scene
        full_l, full_r, calib = to_grey(scene.left), to_grey(scene.right), scene.calib
        info: dict[str, Any] = {
            "model": "synthetic (exact)",
            "approximate": False,
            "median_abs_dy_px": 0.0,
            "up": scene.up.tolist(),
        }
    else:
        full_l, full_r, calib, info = _cached_rectification(pair)
    h, w = full_l.shape
    size = (width, max(1, round(h * width / w)))
    small = [
        np.asarray(cv2.resize(img, size, interpolation=cv2.INTER_AREA), dtype=np.float32) for img in (full_l, full_r)
    ]
    return RectifiedWork(small[0], small[1], calib.rescaled(*size), {**info, "full_size": [w, h]})


def _cached_rectification(pair: Pair) -> tuple[np.ndarray, np.ndarray, Calibration, dict[str, Any]]:
    from services.worker.pipeline.geometry.image import to_grey

    assert pair.folder is not None
    params = DEFAULT_PARAMS.rectify
    sizes = [p.stat().st_size for p in sorted(pair.folder.iterdir()) if p.is_file()]
    key = hashlib.sha1(f"{pair.name}|{params.model_dump_json()}|{sizes}".encode()).hexdigest()[:12]
    path = CACHE_DIR / "rectified" / f"{pair.name}-{key}.npz"
    if path.is_file():
        with np.load(path) as data:
            meta = json.loads(str(data["meta"]))
            return data["left"], data["right"], Calibration.model_validate(meta["calib"]), meta["info"]
    from benchmarks.rectification import _models
    from services.worker.pipeline.rectify import rectify_pair
    from services.worker.pipeline.run import rover_up_in_print_camera

    left, right = load_raw(pair)
    left_model, right_model = _models(pair.folder)
    rect = rectify_pair(left, right, left_model, right_model, params=params)
    rotation = rect.rotation_cam_to_rover
    info = {
        "model": left_model.kind + (" (nominal)" if rect.info["approximate"] else ""),
        "approximate": bool(rect.info["approximate"]),
        "median_abs_dy_px": rect.residuals.get("median_abs_dy_px"),
        "up": None if rotation is None else rover_up_in_print_camera(np.asarray(rotation)).tolist(),
    }
    grey_l, grey_r = to_grey(rect.left), to_grey(rect.right)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = json.dumps({"calib": rect.calib.model_dump(mode="json"), "info": to_jsonable(info)})
    np.savez_compressed(path, left=grey_l, right=grey_r, meta=np.array(meta))
    return grey_l, grey_r, rect.calib, info
