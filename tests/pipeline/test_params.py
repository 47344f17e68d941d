"""The parameters model (services/worker/pipeline/params.py): user-settable values stated once."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from services.worker.pipeline.params import DEFAULT_PARAMS, CloudParams, PrintParams
from shared.schemas import JobOptions

MIRRORED = [
    (PrintParams, "print_size_mm"),
    (PrintParams, "base_thickness_mm"),
    (PrintParams, "vertical_exaggeration"),
    (PrintParams, "voxel_resolution"),
    (CloudParams, "depth_min_m"),
    (CloudParams, "depth_max_m"),
]


@pytest.mark.parametrize(("model", "name"), MIRRORED)
def test_mirrored_fields_take_job_options_default_and_bounds(model: type, name: str) -> None:
    mine, theirs = model.model_fields[name], JobOptions.model_fields[name]
    assert mine.default == theirs.default and mine.metadata == theirs.metadata


def test_voxel_resolution_has_one_lower_bound() -> None:
    with pytest.raises(ValidationError):
        PrintParams(voxel_resolution=16)
    with pytest.raises(ValidationError):
        JobOptions(voxel_resolution=16)


def test_deployment_limits_are_not_pipeline_parameters() -> None:
    assert "max_work_pixels" not in type(DEFAULT_PARAMS.inputs).model_fields
    assert "max_image_pixels" not in type(DEFAULT_PARAMS.inputs).model_fields
    assert "strict" not in type(DEFAULT_PARAMS).model_fields
