"""The membrane fill of the masked print (masked.py): skipping pieces nobody reads changes nothing read."""

from __future__ import annotations

import numpy as np
import pytest

from services.worker.pipeline.printable.masked import harmonic_fill


@pytest.mark.parametrize("seed", range(4))
def test_harmonic_fill_of_the_needed_pieces_equals_the_whole_fill_there(seed: int) -> None:
    rng = np.random.default_rng(seed)
    shape = (40, 50)
    ii, jj = np.mgrid[0 : shape[0], 0 : shape[1]]
    heights = np.sin(ii / 7.0) + 0.1 * jj
    known = rng.random(shape) < 0.7
    known[:, 20] = True  # a known column: the unknown nodes left and right of it are separate pieces
    needed = jj < 20
    whole = harmonic_fill(np.where(known, heights, 0.0), known)
    part = harmonic_fill(np.where(known, heights, 0.0), known, needed=needed)
    np.testing.assert_allclose(part[needed], whole[needed], rtol=0, atol=1e-12)
    # Unknown nodes in pieces that hold no needed node keep the value given; known ones never change.
    skipped = ~known & (jj > 20)
    assert skipped.any()
    np.testing.assert_array_equal(part[skipped], 0.0)
    np.testing.assert_array_equal(part[known], heights[known])
    assert np.abs(whole[skipped]).max() > 0  # the whole fill did solve them
