"""Synthetic Navcam panoramas for the benchmarks, rendered once and kept in ``out/bench-cache/navcam``.

A panorama's first pairs do not depend on how many are rendered, so one file per (seed,
binning) holds the most pairs rendered so far; the key includes a hash of the synth package's
sources, so a change to the renderer renders afresh.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.common.paths import CACHE_DIR, ROOT
from services.worker.pipeline.geometry.dem import Dem

__all__ = ["cached_panorama", "run_inputs"]

_SYNTH = ROOT / "services" / "worker" / "pipeline" / "synth"


def _code_hash() -> str:
    digest = hashlib.sha256()
    for path in sorted(_SYNTH.glob("*.py")):
        digest.update(path.read_bytes())
    return digest.hexdigest()[:12]


def _path(seed: int, binning: int) -> Path:
    return CACHE_DIR / "navcam" / f"seed{seed}-bin{binning}-{_code_hash()}.npz"


def cached_panorama(seed: int, n_pairs: int, binning: int, *, render: bool = True) -> dict[str, Any]:
    """Return ``{"pairs": [{left, right, models, source}], "dem": Dem, "info": dict}`` with ≥ ``n_pairs`` pairs.

    Parameters
    ----------
    seed, n_pairs, binning : int
        As :func:`~services.worker.pipeline.synth.navcam.make_panorama`.
    render : bool
        Render (and cache) when the cache lacks the pairs; False raises ``FileNotFoundError``.
    """
    from services.worker.pipeline.camera import from_dict

    path = _path(seed, binning)
    if path.is_file():
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            if len(meta["pairs"]) >= n_pairs:
                pairs = [
                    {
                        "left": data[f"left{k}"],
                        "right": data[f"right{k}"],
                        "models": tuple(from_dict(m) for m in p["models"]),
                        "source": p["source"],
                        "info": p["info"],
                    }
                    for k, p in enumerate(meta["pairs"])
                ]
                dem = Dem(data["dem_height"], data["dem_sigma"], data["dem_count"], data["dem_measured"],
                          data["dem_origin"], float(meta["dem"]["cell_m"]), str(meta["dem"]["frame"]))  # fmt: skip
                return {"pairs": pairs, "dem": dem, "info": meta["info"]}
    if not render:
        raise FileNotFoundError(f"{path} lacks {n_pairs} pairs: run the benchmark's accuracy part first")
    return _render(seed, n_pairs, binning, path)


def _render(seed: int, n_pairs: int, binning: int, path: Path) -> dict[str, Any]:
    from services.worker.pipeline.synth.navcam import make_panorama

    pano = make_panorama(seed, n_pairs, binning=binning)
    print(f"rendered panorama seed {seed}: {n_pairs} pairs in {pano.info['seconds']:.0f} s", flush=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, np.ndarray] = {}
    meta_pairs = []
    for k, pair in enumerate(pano.pairs):
        arrays[f"left{k}"], arrays[f"right{k}"] = pair.left, pair.right
        meta_pairs.append({"models": [m.to_dict() for m in pair.models], "source": pair.source, "info": pair.info})
    dem = pano.dem
    meta = {"pairs": meta_pairs, "info": pano.info, "dem": {"cell_m": dem.cell_m, "frame": dem.frame}}
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, dem_height=dem.height, dem_sigma=dem.sigma, dem_count=dem.count,
                        dem_measured=dem.measured, dem_origin=dem.origin, meta=np.array(json.dumps(meta)),
                        **arrays)  # fmt: skip
    tmp.replace(path)
    return cached_panorama(seed, n_pairs, binning)


def run_inputs(pano: dict[str, Any]) -> list[Any]:
    """The panorama's pairs as pipeline inputs: raw frames, their CAHVORE models, their sources."""
    from services.worker.pipeline.run import RunInput

    return [RunInput(p["left"], p["right"], camera_models=p["models"], source=dict(p["source"])) for p in pano["pairs"]]
