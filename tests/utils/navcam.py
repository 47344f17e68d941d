"""Two overlapping synthetic Navcam pairs, as a user would upload them: raw PNG frames and model JSON.

Rendered once per process by the project's own panorama synthesiser (``pipeline.synth.navcam``:
the sol-395 CAHVORE models panned about the mast, over a procedural terrain), binned 2 × 2 so a
multi-pair job stays a few seconds per pair.  The service tests upload them as a multi-pair job.
"""

from __future__ import annotations

import io
import json
from functools import lru_cache

import numpy as np
from PIL import Image

#: One multipart file part: (field name, (file name, bytes, media type)).
Part = tuple[str, tuple[str, bytes, str]]


def _png(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG")
    return buf.getvalue()


@lru_cache(maxsize=4)
def navcam_pairs(seed: int = 1, n_pairs: int = 2) -> tuple[tuple[bytes, bytes, bytes, bytes], ...]:
    """Return ``n_pairs`` overlapping pairs as (left PNG, right PNG, left model JSON, right model JSON)."""
    from services.worker.pipeline.synth.navcam import make_panorama

    pano = make_panorama(seed=seed, n_pairs=n_pairs, binning=2)
    out = []
    for pair in pano.pairs:
        models = [json.dumps(m.to_dict()).encode() for m in pair.models]
        out.append((_png(pair.left), _png(pair.right), models[0], models[1]))
    return tuple(out)


def pair_parts(pairs: tuple[tuple[bytes, bytes, bytes, bytes], ...], *, flat: tuple[int, ...] = ()) -> list[Part]:
    """Multipart parts of a multi-pair upload; pairs listed in ``flat`` get blank (textureless) frames."""
    parts: list[Part] = []
    for k, (left, right, left_model, right_model) in enumerate(pairs):
        if k in flat:
            shape = Image.open(io.BytesIO(left)).size[::-1]
            left = right = _png(np.full(shape, 90, np.uint8))
        parts += [
            ("left", (f"left{k}.png", left, "image/png")),
            ("right", (f"right{k}.png", right, "image/png")),
            ("left_model", (f"left{k}_model.json", left_model, "application/json")),
            ("right_model", (f"right{k}_model.json", right_model, "application/json")),
        ]
    return parts
