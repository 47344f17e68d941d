"""The stage's verdict: a route whose solid fails the check raises instead of returning it."""

from __future__ import annotations

import pytest

from services.worker.pipeline import printable
from services.worker.pipeline.printable import make_printable, masked, solid
from shared.errors import NotPrintableError
from tests.pipeline.printable.helpers import PARAMS, sine_sheet


def test_a_broken_result_raises_not_printable(monkeypatch):
    real = printable.check_printable

    def leaky(vertices, faces):
        return {**real(vertices, faces[:-1]), "faces": len(faces)}

    monkeypatch.setattr(solid, "check_printable", leaky)
    monkeypatch.setattr(masked, "check_printable", leaky)
    for footprint in ("bbox", "measured"):
        with pytest.raises(NotPrintableError, match="not printable") as err:
            make_printable(sine_sheet(nx=31, ny=25), "solid", PARAMS, footprint=footprint)
        assert err.value.fields["route"] == "solid"
