import subprocess
import sys
import uuid
from pathlib import Path

import pytest
from pydantic import ValidationError

from shared.schemas import (
    ARTIFACT_MEDIA_TYPES,
    INPUT_NAMES,
    JobCreate,
    JobKind,
    JobOptions,
    JobStatus,
    JobUpload,
    RoverSource,
    TaskInputs,
    TaskPayload,
)

ROOT = Path(__file__).resolve().parents[2]


def test_final_statuses():
    assert {s for s in JobStatus if s.final} == {JobStatus.succeeded, JobStatus.failed, JobStatus.cancelled}


def test_artifact_names_are_plain_file_names():
    for name in [*ARTIFACT_MEDIA_TYPES, *INPUT_NAMES]:
        assert "/" not in name and "\\" not in name and not name.startswith(".")
    assert ARTIFACT_MEDIA_TYPES["printable.stl"] == "model/stl"
    assert {"printable.obj", "printable.3mf", "metrics.json", "preview.png", "disparity.png"} <= set(
        ARTIFACT_MEDIA_TYPES
    )


def test_rover_source_accepts_integer_sclk():
    src = RoverSource(mission="msl", sol=100, sclk=398373245, camera="navcam")
    assert src.sclk == "398373245"


@pytest.mark.parametrize(
    "bad",
    [
        {"mission": "viking", "sol": 1, "sclk": "1"},
        {"mission": "msl", "sol": -1, "sclk": "1"},
        {"mission": "msl", "sol": 1, "sclk": "http://evil/"},
        {"mission": "msl", "sol": 1, "sclk": True},
        {"mission": "msl", "sol": 1, "sclk": "1", "camera": "mastcam"},
        {"mission": "msl", "sol": 1, "sclk": "1", "url": "http://x"},
    ],
)
def test_rover_source_rejects(bad):
    with pytest.raises(ValidationError):
        RoverSource.model_validate(bad)


def test_job_create_defaults_options():
    body = JobCreate.model_validate({"source": {"mission": "m2020", "sol": 5, "sclk": "667000000.5"}})
    assert body.options == JobOptions()


def test_job_upload_documents_files_and_every_option():
    schema = JobUpload.model_json_schema()
    for part in ("left", "right", "calibration", "left_model", "right_model", "dem"):
        assert schema["properties"][part]["format"] == "binary"
    assert set(JobOptions.model_fields) <= set(schema["properties"])
    # left/right are required (a DEM upload sends `dem` instead: the route checks that, the schema cannot).
    assert set(schema["required"]) == {"left", "right"}


def test_task_inputs_only_take_fixed_names():
    TaskInputs(left="left.tif", right="right.tif", calibration="calibration.json")
    with pytest.raises(ValidationError):
        TaskInputs(left="../left.png", right="right.png")


def test_task_payload_round_trip_and_kind_rules():
    payload = TaskPayload(
        job_id=uuid.uuid4(),
        kind=JobKind.upload,
        options=JobOptions(),
        inputs=TaskInputs(left="left.png", right="right.png"),
    )
    assert TaskPayload.model_validate(payload.model_dump(mode="json")) == payload
    # Options travel as the user set them, so the worker still tells an unset depth_max_m from a set one.
    for options, stated in ((JobOptions(print_size_mm=80.0), None), (JobOptions(depth_max_m=10.0), 10.0)):
        sent = TaskPayload(job_id=uuid.uuid4(), kind=JobKind.upload, options=options, inputs=payload.inputs)
        assert TaskPayload.model_validate(sent.model_dump(mode="json")).options.stated_depth_max_m() == stated
    with pytest.raises(ValidationError, match="needs inputs"):
        TaskPayload(job_id=uuid.uuid4(), kind=JobKind.upload, options=JobOptions())
    with pytest.raises(ValidationError, match="needs a source"):
        TaskPayload(job_id=uuid.uuid4(), kind=JobKind.rover, options=JobOptions())


def test_every_job_option_states_its_default_and_reason() -> None:
    from shared.schemas import JobOptions

    for name, info in JobOptions.model_fields.items():
        assert info.description and "Default" in info.description, name


def test_metrics_report_round_trips_and_leaves_out_what_does_not_apply() -> None:
    from shared.report import MetricsReport

    example = MetricsReport.model_json_schema()["$defs"]
    sections = {
        name: example[model]["examples"][0]
        for name, model in [
            ("input", "InputReport"), ("stereo", "StereoReport"), ("cloud", "CloudReport"),
            ("completion", "CompletionReport"), ("printable", "PrintableReport"), ("resources", "ResourcesReport"),
        ]
    }  # fmt: skip
    report = MetricsReport.model_validate(
        {"schema_version": 2, "options": {}, **sections, "artifacts": ["printable.stl"], "notes": []}
    )
    data = report.to_json()
    assert "source" not in data and "ground_truth" not in data and data["printable"]["print_mode"] == "solid"
    assert MetricsReport.model_validate(data) == report


def test_footprint_defaults_to_measured_and_a_region_goes_with_footprint_region_only():
    from shared.schemas import Footprint, Region

    assert JobOptions().footprint is Footprint.measured and JobOptions().region is None
    bounds = {"e_min": -4.0, "e_max": 4.0, "n_min": 1.0, "n_max": 9.0}
    options = JobOptions(footprint="region", region=bounds)
    assert options.region == Region(**bounds)
    for bad in (
        {"footprint": "region"},  # no region
        {"region": bounds},  # a region without footprint=region
        {"footprint": "region", "region": {**bounds, "e_max": -4.0}},  # empty
        {"footprint": "region", "region": {**bounds, "n_min": float("nan")}},  # not finite
        {"footprint": "region", "region": {"e_min": 0.0, "e_max": 1.0, "n_min": 0.0}},  # missing bound
        {"footprint": "hexagon"},
    ):
        with pytest.raises(ValidationError):
            JobOptions.model_validate(bad)


def test_options_and_settings_load_without_the_service_models():
    # The CLI and the pipeline import shared.schemas and shared.config on every run; the HTTP
    # contract's models load on first use of one of their names, and then every name resolves.
    code = (
        "import sys, shared.schemas as s, shared.config; "
        "print(sorted(m for m in ('shared.schemas.service', 'shared.schemas.tasks') if m in sys.modules)); "
        "[getattr(s, name) for name in s.__all__]; "
        "print(sorted(m for m in ('shared.schemas.service', 'shared.schemas.tasks') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.split("\n")[:2] == ["[]", "['shared.schemas.service', 'shared.schemas.tasks']"]
    import shared.schemas as schemas

    assert schemas.JobPublic is schemas.service.JobPublic
    with pytest.raises(AttributeError, match="no attribute 'NoSuchName'"):
        schemas.NoSuchName  # noqa: B018
