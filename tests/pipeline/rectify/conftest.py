"""The rig, its two rendered views and their model-only rectification, shared by the rectification tests."""

from __future__ import annotations

import numpy as np
import pytest

from services.worker.pipeline.rectify import RectifiedPair, rectify_pair
from tests.pipeline.rectify.helpers import MODEL_ONLY, Rig, Views, cahvor, render, rotation


@pytest.fixture(scope="module")
def rig() -> Rig:
    left = cahvor(np.zeros(3), np.eye(3), (242.0, 177.5), (0.0, 0.03, -0.01))
    # Toe-in, pitch and roll of a few tenths of a degree, a slightly uneven baseline, other optics.
    right = cahvor(np.array([0.3, 0.004, 0.01]), rotation(0.4, -1.5, 0.6), (237.0, 183.0), (0.0, 0.025, 0.004))
    return left, right


@pytest.fixture(scope="module")
def views(rig: Rig) -> Views:
    return render(rig[0]), render(rig[1])


@pytest.fixture(scope="module")
def rectified(rig: Rig, views: Views) -> RectifiedPair:
    return rectify_pair(views[0], views[1], rig[0], rig[1], params=MODEL_ONLY)
