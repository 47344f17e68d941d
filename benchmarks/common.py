"""Plumbing shared by the benchmark scripts: data folders, stereo pairs, result files, tables.

Every benchmark writes ``benchmarks/results/<name>.json`` through :func:`write_results`
(with the machine's facts and load, so figures measured under load say so) and
``benchmarks/report.py`` turns those files into ``docs/BENCHMARKS.md``.  The study's own
figures (``../shared/paper-notes.md``) live in :data:`STUDY` so that every script prints
them beside its own numbers and the report puts them in the same tables.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from services.worker.pipeline.jsonio import to_jsonable
from services.worker.pipeline.params import DEFAULT_PARAMS
from shared.errors import ExtrasMissingError, MissingWeightsError
from shared.schemas import (
    STUDY_CALIBRATION,
    Calibration,
    CompletionMethod,
    JobOptions,
    OutputFormat,
    PrintMode,
    StereoMethod,
)

ROOT = Path(__file__).resolve().parents[1]
RESULTS_DIR = ROOT / "benchmarks" / "results"
#: Rectified pairs are deterministic and slow (SIFT refinement): kept between runs here (git-ignored).
CACHE_DIR = ROOT / "out" / "bench-cache"
SHARED_DATA = ROOT.parent / "shared" / "data"
#: The pipeline's (and the study's) depth range, metres.
DEPTH_RANGE = (DEFAULT_PARAMS.cloud.depth_min_m, DEFAULT_PARAMS.cloud.depth_max_m)
#: The study's matchers; every other method is ours or learned.
STUDY_STEREO = (StereoMethod.sgbm, StereoMethod.sgbm_wls)
LEARNED_STEREO = (StereoMethod.mccnn, StereoMethod.psmnet, StereoMethod.raft)
#: The pair the report's Mars figures show: a Mars 2020 pair whose near ground (≈ 3–10 m) fills
#: the lower half of the frame, so both the study's and the calibrated clouds have terrain.
EXAMPLE_PAIR = "m20_ncam_sol0395_sclk0702014384_t01"
#: Working width of every Mars comparison: the study's 640 px, so "after rectification" differs
#: from "before" only by the geometry, not by resolution.
WORK_WIDTH = 640

#: The study's figures (../shared/paper-notes.md): "paper" = its tables, "code" = its published
#: code run on our shared data on this machine kind.
STUDY: dict[str, Any] = {
    "middlebury": {
        "paper": {
            "sgbm": {"valid": 0.763, "mae_both_valid": 3.224, "rmse_both_valid": 9.892, "bad_1": 0.182, "bad_4": 0.126},
            "raft": {"valid": 1.000, "mae_both_valid": 0.729, "rmse_both_valid": 3.049, "bad_1": 0.111, "bad_4": 0.031},
        },
        "code": {
            "sgbm": {"valid": 0.739, "mae_both_valid": 2.353, "rmse_both_valid": 6.03, "bad_1": 0.174, "bad_4": 0.105},
            "sgbm-wls": {
                "valid": 0.829,
                "mae_both_valid": 3.525,
                "rmse_both_valid": 7.08,
                "bad_1": 0.353,
                "bad_4": 0.157,
            },
        },
        "code_motorcycle": {"sgbm": {"valid": 0.832, "mae_both_valid": 1.416, "bad_4": 0.063, "seconds": 0.29}},
        "target": {"valid": 0.85, "mae_both_valid": 1.2, "bad_4": 0.06},
    },
    "mars": {
        "paper": {
            "sgbm": {
                "valid_disparity_fraction": 0.560,
                "valid_depth_fraction": 0.524,
                "reprojection_valid_fraction": 0.519,
                "photometric_error": 0.153,
                "edge_alignment": 0.174,
                "median_disparity_px": 44.0,
                "median_depth_m": 1.759,
                "disparity_gradient": 0.098,
            },
            "raft": {
                "valid_disparity_fraction": 0.998,
                "valid_depth_fraction": 0.969,
                "reprojection_valid_fraction": 0.748,
                "photometric_error": 0.166,
                "edge_alignment": 0.130,
                "median_disparity_px": 81.1,
                "median_depth_m": 0.862,
                "disparity_gradient": 0.147,
            },
        },
        "code": {
            "sgbm-wls": {
                "valid_disparity_fraction": 0.455,
                "valid_depth_fraction": 0.366,
                "reprojection_valid_fraction": 0.440,
                "photometric_error": 0.064,
                "edge_alignment": 0.164,
                "median_disparity_px": 26.6,
            },
        },
        "raw_misalignment_px": {"mean": 8.0, "worst": 11.2},
    },
    "completion": {
        "paper": {
            "sgbm": {
                "alpha": (0.0127, 0.904, 0.181, 3300, 6700, 69.5, 0.799),
                "poisson": (0.0553, 0.698, 0.741, 14100, 28100, 21.4, 0.973),
                "diffusion": (0.0592, 0.591, 0.697, 11800, 22100, 35.8, 0.946),
            },
            "raft": {
                "alpha": (0.0089, 0.874, 0.015, 4100, 5600, 893.8, 0.100),
                "poisson": (0.0650, 0.901, 0.605, 9800, 19400, 1.6, 0.996),
                "diffusion": (0.0182, 0.914, 0.149, 12200, 23700, 4.0, 0.988),
            },
        },
        "keys": ("chamfer", "coverage", "novelty", "vertices", "faces", "components", "lcc"),
    },
    "ablation": {
        "paper": {
            "alpha": (0.0579, 0.304, 0.000, 779.6, 0.013),
            "poisson": (0.0370, 0.755, 0.324, 1.0, 1.000),
            "diffusion": (0.0117, 0.840, 0.110, 1.0, 1.000),
        },
        "code": {
            "alpha": (0.0578, 0.304, 0.000, 777.8, None),
            "poisson": (0.0368, 0.758, 0.318, 1.0, None),
            "diffusion": (0.0116, 0.839, 0.109, 1.0, None),
        },
        "truth": (0.0067, 0.966, 0.000, 1.0, 1.000),
        "keys": ("chamfer", "coverage", "novelty", "components", "lcc"),
        "wall_seconds_36_runs": 612.0,
    },
    "printable": {
        "paper": {
            "poisson": {"vertices": 185_700, "faces": 374_400},
            "alpha": {"vertices": 92_100, "faces": 186_100},
            "hybrid": {"vertices": 192_400, "faces": 387_400},
            "diffusion": {"vertices": 95_800, "faces": 193_200},
        },
        "note": "10 scenes each; all single-component and watertight",
    },
    "speed": {
        "job_synthetic_s": 14.9,
        "job_synthetic_printable_s": 12.7,
        "job_mars2020_s": 35.0,
        "job_mars2020_printable_s": 31.7,
        "peak_rss_gb": (0.7, 1.1),
        "ablation_36_runs_s": 612.0,
        "target_job_s": 3.0,
        "target_ablation_s": 30.0,
    },
}


# --------------------------------------------------------------------------- result files


def machine_facts() -> dict[str, Any]:
    """Describe the machine and its current load (other engineers share the cores).

    Returns
    -------
    dict
        ``cpus``, ``loadavg_1m/5m/15m``, ``python``, ``platform``, ``commit``, ``loaded``
        (True when the 1-minute load exceeds the core count: absolute timings are then
        pessimistic, ratios measured in one run still hold).
    """
    load = os.getloadavg()
    cpus = os.cpu_count() or 1
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=False
        ).stdout.strip()
    except OSError:
        commit = ""
    return {
        "cpus": cpus,
        "loadavg_1m": round(load[0], 2),
        "loadavg_5m": round(load[1], 2),
        "loadavg_15m": round(load[2], 2),
        "loaded": load[0] > cpus,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "commit": commit,
    }


def write_results(name: str, payload: dict[str, Any], *, quick: bool, started: float, out: Path | None = None) -> Path:
    """Write ``payload`` (with ``meta``) to ``benchmarks/results/<name>.json``.

    Parameters
    ----------
    name : str
        Benchmark name (file stem).
    payload : dict
        Tables and figures; numpy values are converted, NaN becomes null.
    quick : bool
        Whether this was the ``--quick`` variant.
    started : float
        ``time.perf_counter()`` at the start of the run (for the wall time).
    out : Path, optional
        Another file to write instead.

    Returns
    -------
    Path
        The file written.
    """
    path = out or RESULTS_DIR / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "benchmark": name,
        "quick": quick,
        "wall_seconds": round(time.perf_counter() - started, 2),
        "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
        **machine_facts(),
    }
    data = _nan_to_none(to_jsonable({"meta": meta, **payload}))
    figures = data.pop("figures", None)
    text = json.dumps(data, indent=1, allow_nan=False)
    if figures is not None:
        # Figure arrays are written compactly: one value per line would multiply the file size.
        text = (
            text[: text.rstrip().rfind("}")].rstrip()
            + ',\n "figures": '
            + json.dumps(figures, separators=(",", ":"), allow_nan=False)
            + "\n}"
        )
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(text + "\n", encoding="utf-8")
    tmp.replace(path)
    print(f"wrote {path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}", flush=True)
    return path


def load_results(name: str, results_dir: Path = RESULTS_DIR) -> Any:
    """Read ``<results_dir>/<name>.json`` (usually a dict); None when the benchmark has not been run."""
    path = results_dir / f"{name}.json"
    if not path.is_file():
        return None
    return json.loads(path.read_text(encoding="utf-8"))


def _nan_to_none(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _nan_to_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_nan_to_none(v) for v in value]
    return value


# --------------------------------------------------------------------------- tables


def mean_rows(rows: Sequence[dict[str, Any]], by: Sequence[str], keys: Sequence[str]) -> list[dict[str, Any]]:
    """Average ``keys`` over the rows sharing the values of ``by`` (NaN/None ignored).

    Parameters
    ----------
    rows : sequence of dict
    by : sequence of str
        Grouping columns, in the order of first appearance.
    keys : sequence of str
        Numeric columns to average; booleans average to a fraction.

    Returns
    -------
    list of dict
        One row per group with the ``by`` columns, each key's mean (None when no finite
        value) and ``n`` (rows in the group).
    """
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault(tuple(row.get(k) for k in by), []).append(row)
    out = []
    for group, members in groups.items():
        mean: dict[str, Any] = dict(zip(by, group, strict=True))
        for key in keys:
            values = [float(m[key]) for m in members if isinstance(m.get(key), (int, float, bool, np.number))]
            finite = [v for v in values if math.isfinite(v)]
            mean[key] = float(np.mean(finite)) if finite else None
        mean["n"] = len(members)
        out.append(mean)
    return out


def format_cell(value: Any, fmt: str) -> str:
    """Format a table cell; None/NaN print as ``–``."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, float, np.number)) and fmt:
        return format(value, fmt)
    return str(value)


def format_table(rows: Sequence[dict[str, Any]], columns: Sequence[tuple[str, str, str]]) -> str:
    """Render rows as a fixed-width text table.

    Parameters
    ----------
    rows : sequence of dict
    columns : sequence of (key, label, format spec)

    Returns
    -------
    str
    """
    cells = [[format_cell(r.get(key), fmt) for key, _, fmt in columns] for r in rows]
    widths = [max([len(label), *(len(c[i]) for c in cells)]) for i, (_, label, _) in enumerate(columns)]
    lines = ["  ".join(label.rjust(w) for (_, label, _), w in zip(columns, widths, strict=True))]
    lines.append("-" * len(lines[0]))
    lines += ["  ".join(c.rjust(w) for c, w in zip(cell, widths, strict=True)) for cell in cells]
    return "\n".join(lines)


def timed(fn: Callable[[], Any]) -> tuple[Any, float]:
    """Call ``fn`` and return ``(result, seconds)``."""
    start = time.perf_counter()
    result = fn()
    return result, time.perf_counter() - start


def downsample(image: np.ndarray, width: int, decimals: int = 2) -> list[list[float | None]]:
    """Shrink a float map to about ``width`` columns (nearest, NaN kept) as rounded nested lists.

    Used for the report's figures, which are drawn from the results JSON only.

    Parameters
    ----------
    image : (H, W) float
    width : int
    decimals : int
        Rounding of the values.

    Returns
    -------
    list of list
        (h, w) values, None where not finite.
    """
    h, w = image.shape
    step = max(1, round(w / width))
    small = np.asarray(image[step // 2 :: step, step // 2 :: step], dtype=np.float64)
    rounded = np.round(small, decimals)
    return [[float(v) if math.isfinite(v) else None for v in row] for row in rounded]


# --------------------------------------------------------------------------- stereo pairs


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
    from services.worker.pipeline.inputs import load_image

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

    from services.worker.pipeline.inputs import to_grey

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

    from services.worker.pipeline.inputs import to_grey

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
    from services.worker.pipeline.inputs import to_grey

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


# --------------------------------------------------------------------------- matching


def learned_status(method: StereoMethod) -> str | None:
    """Why a learned matcher cannot run here (``"not configured"`` …), or None when it can."""
    from shared.config import get_settings

    if method in (StereoMethod.raft, StereoMethod.raft_realtime) and not get_settings().raft_weights:
        return "not configured (MARSPRINT_RAFT_WEIGHTS unset)"
    return None


def match(
    left: np.ndarray, right: np.ndarray, method: StereoMethod, calib: Calibration | None, *, study_range: bool
) -> tuple[np.ndarray | None, float, str | None]:
    """Run one matcher the way the benchmark compares them.

    Parameters
    ----------
    left, right : (H, W) float32
        Grey pair in [0, 1].
    method : StereoMethod
    calib : Calibration or None
        Calibration of the pair (bounds the search with the depth range, as ``run.reconstruct``).
    study_range : bool
        Give the study's matchers its fixed 96 disparities (its way), ignoring ``calib``.

    Returns
    -------
    disparity : (H, W) float32 or None
        NaN invalid; None when the method cannot run here.
    seconds : float
    status : str or None
        Why it did not run (weights not configured, extras missing), else None.
    """
    from services.worker.pipeline.stereo import compute_disparity
    from services.worker.prepare import learned_config
    from shared.config import get_settings

    reason = learned_status(method)
    if reason:
        return None, 0.0, reason
    params = DEFAULT_PARAMS.stereo
    start = time.perf_counter()
    try:
        if study_range and method in STUDY_STEREO:
            disp = compute_disparity(left, right, method, params)
        else:
            disp = compute_disparity(
                left, right, method, params, calib=calib, depth_range_m=DEPTH_RANGE,
                learned=learned_config(get_settings()), learned_params=DEFAULT_PARAMS.learned,
            )  # fmt: skip
    except (MissingWeightsError, ExtrasMissingError) as exc:
        return None, 0.0, f"{exc.code}: {exc.detail}"
    return disp, time.perf_counter() - start, None


def study_options(completion: CompletionMethod = CompletionMethod.poisson) -> JobOptions:
    """The study's job as our pipeline's options: SGBM-WLS, ``completion``, voxel print at 220, OBJ."""
    return JobOptions(
        stereo=StereoMethod.sgbm_wls,
        completion=completion,
        print_mode=PrintMode.voxel,
        voxel_resolution=DEFAULT_PARAMS.printing.voxel_resolution,
        formats=[OutputFormat.obj],
    )


def parse_methods(text: str) -> list[StereoMethod]:
    """Parse a comma-separated list of stereo method names."""
    return [StereoMethod(m.strip()) for m in text.split(",") if m.strip()]
