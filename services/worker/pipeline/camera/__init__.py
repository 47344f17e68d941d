"""JPL camera models — CAHV, CAHVOR and CAHVORE — parsed, projected and inverted.

Modules: ``model`` (:class:`CameraModel`: validation, projection, casting, resizing),
``numerics`` (the lens models' Newton solver), ``parsers`` (API records, PDS3 labels, our
JSON; :func:`load_camera_model` detects which) and ``nominal`` (MSL Navcam/Hazcam models for
records without one).  The names below are re-exported so that callers may write
``camera.load_camera_model``.
"""

from services.worker.pipeline.camera.model import (
    CAMERA_FRAME,
    MODEL_FORMAT,
    ROVER_NAV_FRAME,
    CameraModel,
    LinearIntrinsics,
)
from services.worker.pipeline.camera.nominal import nominal_model
from services.worker.pipeline.camera.parsers import (
    from_api_record,
    from_dict,
    load_camera_model,
    parse_component_list,
    parse_pds3_label,
    record_image_size,
)

__all__ = [
    "CAMERA_FRAME",
    "MODEL_FORMAT",
    "ROVER_NAV_FRAME",
    "CameraModel",
    "LinearIntrinsics",
    "from_api_record",
    "from_dict",
    "load_camera_model",
    "nominal_model",
    "parse_component_list",
    "parse_pds3_label",
    "record_image_size",
]
