"""The methods besides the default: dispatched with their configuration, never loaded by the default."""

from __future__ import annotations

import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from services.worker.pipeline.params import DEFAULT_PARAMS
from services.worker.pipeline.stereo import compute_disparity, match_pair
from shared.schemas import StereoMethod

PARAMS = DEFAULT_PARAMS.stereo


# --- learned methods are dispatched, not implemented here -----------------------------------


def test_learned_methods_are_dispatched_with_their_configuration(monkeypatch: pytest.MonkeyPatch) -> None:
    from services.worker.pipeline.learned.runtime import LearnedConfig, LearnedRun
    from services.worker.pipeline.params import LearnedParams

    calls: list[tuple[StereoMethod, int | None, LearnedConfig, LearnedParams]] = []

    def infer_learned(
        left: np.ndarray,
        right: np.ndarray,
        method: StereoMethod,
        config: LearnedConfig,
        *,
        max_disparity: int | None,
        iters: int | None,
        params: LearnedParams,
    ) -> LearnedRun:
        calls.append((method, max_disparity, config, params))
        out = np.full(left.shape, 5.0, np.float32)
        out[0, 0] = -1.0
        return LearnedRun(out, {"method": str(method), "device": "cpu", "seconds": 0.0})

    fake = types.ModuleType("services.worker.pipeline.learned")
    fake.infer_learned = infer_learned  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "services.worker.pipeline.learned", fake)
    img = np.random.default_rng(0).random((30, 40)).astype(np.float32)
    disp = compute_disparity(img, img, StereoMethod.raft, PARAMS)
    assert calls[-1][:2] == (StereoMethod.raft, None)
    assert np.isnan(disp[0, 0]) and np.all(disp.ravel()[1:] == 5.0)
    config, tiles = LearnedConfig(device="cpu"), LearnedParams(tile_overlap_rows=8)
    match = match_pair(img, img, StereoMethod.psmnet, PARAMS, max_disparity=20, learned=config, learned_params=tiles)
    assert calls[-1] == (StereoMethod.psmnet, 32, config, tiles)
    assert match.learned_info == {"method": "psmnet", "device": "cpu", "seconds": 0.0}
    assert match_pair(img, img, StereoMethod.sgbm, PARAMS).learned_info is None


def test_the_default_method_does_not_enter_this_module() -> None:
    # A fresh process: the suite's other tests may have loaded the module already.
    code = (
        "import sys\n"
        "import numpy as np\n"
        "from services.worker.pipeline.params import DEFAULT_PARAMS\n"
        "from services.worker.pipeline.stereo import match_pair\n"
        "from shared.schemas import JobOptions\n"
        "img = np.random.default_rng(0).random((40, 64)).astype(np.float32)\n"
        "match_pair(img, img, JobOptions().stereo, DEFAULT_PARAMS.stereo)\n"
        "print('services.worker.pipeline.stereo_alternatives' in sys.modules)\n"
    )
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
