"""Reading camera models: raw-image API records, PDS3 labels, our JSON and ``nominal:<INSTRUMENT>``.

Owns the text formats — the API's ``camera_model_component_list`` (Mars 2020
``camera.camera_model_component_list``, MSL's top-level one; an MSL record without a model
falls back to :func:`~services.worker.pipeline.camera.nominal.nominal_model`, flagged
approximate), a PDS3 label's ``GEOMETRIC_CAMERA_MODEL_PARMS`` group, our JSON
(:meth:`CameraModel.to_dict`) — and :func:`load_camera_model`, which detects which one it has.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from services.worker.pipeline.camera.model import MODEL_FORMAT, ROVER_NAV_FRAME, CameraModel
from services.worker.pipeline.camera.nominal import nominal_model
from shared.errors import CameraModelError

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "from_api_record",
    "from_dict",
    "load_camera_model",
    "parse_component_list",
    "parse_pds3_label",
    "record_image_size",
    "record_rover_pose",
]

#: Vectors per model type (C, A, H, V[, O, R[, E]]); CAHVORE adds two scalars (mtype, mparm).
_GROUPS = {"CAHV": 4, "CAHVOR": 6, "CAHVORE": 7}
_GROUP_RE = re.compile(r"\(([^()]*)\)")
_NUMBER_RE = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")


def _numbers(text: str, what: str) -> list[float]:
    parts = [p.strip() for p in text.split(",") if p.strip()]
    # PDS3 values may carry units, e.g. "2.9 <rad>".
    parts = [re.sub(r"<[^>]*>", "", p).strip() for p in parts]
    if not parts or not all(_NUMBER_RE.match(p) for p in parts):
        raise CameraModelError(f"{what}: expected numbers, got {text!r}", value=text)
    return [float(p) for p in parts]


def parse_component_list(
    text: str,
    model_type: str | None = None,
    *,
    width: int | None = None,
    height: int | None = None,
    frame: str = ROVER_NAV_FRAME,
    meta: dict[str, Any] | None = None,
) -> CameraModel:
    """Parse a raw-image API ``camera_model_component_list`` string.

    Parameters
    ----------
    text : str
        ``(C);(A);(H);(V)[;(O);(R)[;(E);mtype;mparm]]`` — three numbers per group.
    model_type : str, optional
        ``camera_model_type`` of the record; inferred from the number of groups when None.
    width, height : int, optional
        Image size the model applies to.
    frame : str
        Reference frame of the vectors.
    meta : dict, optional
        Provenance kept on the model.

    Returns
    -------
    CameraModel
    """
    if not isinstance(text, str) or not text.strip():
        raise CameraModelError("camera model component list is empty", value=text)
    groups = [_numbers(g, "camera model component") for g in _GROUP_RE.findall(text)]
    tail = _GROUP_RE.sub("", text)
    scalars = [_numbers(s, "camera model scalar")[0] for s in tail.split(";") if s.strip()]
    if any(len(g) != 3 for g in groups):
        raise CameraModelError(f"every camera model vector needs 3 numbers: {text!r}", value=text)
    kind = (model_type or {4: "CAHV", 6: "CAHVOR", 7: "CAHVORE"}.get(len(groups), "")).upper()
    if kind not in _GROUPS:
        raise CameraModelError(f"cannot tell the camera model type of {text!r}", value=text, type=model_type)
    if len(groups) != _GROUPS[kind] or (kind == "CAHVORE" and len(scalars) != 2) or (kind != "CAHVORE" and scalars):
        want = _GROUPS[kind] + (2 if kind == "CAHVORE" else 0)
        raise CameraModelError(
            f"{kind} needs {want} components, got {len(groups)} vectors and {len(scalars)} scalars",
            value=text,
            type=kind,
        )
    return _from_components(kind, groups, scalars, width=width, height=height, frame=frame, meta=dict(meta or {}))


def _from_components(kind: str, vectors: list[list[float]], scalars: list[float], **fields: Any) -> CameraModel:
    """Build a model from its C, A, H, V[, O, R[, E]] vectors and CAHVORE's two scalars."""
    arrays: list[FloatArray | None] = [np.array(v, dtype=np.float64) for v in vectors]
    arrays += [None] * (7 - len(arrays))
    c, a, h, v, o, r, e = arrays
    if c is None or a is None or h is None or v is None:
        raise CameraModelError(f"{kind} model needs at least C, A, H and V", type=kind)
    mtype, mparm = (_model_type_int(scalars[0]), scalars[1]) if kind == "CAHVORE" else (1, 0.0)
    return CameraModel(kind, c=c, a=a, h=h, v=v, o=o, r=r, e=e, mtype=mtype, mparm=mparm, **fields)


def _model_type_int(value: float) -> int:
    if value != int(value):
        raise CameraModelError(f"CAHVORE model type must be an integer, got {value}", mtype=value)
    return int(value)


def _odl_assignments(text: str) -> list[tuple[str, str]]:
    """``KEY = VALUE`` pairs of a PDS3 (ODL) label, parenthesised values joined across lines."""
    out: list[tuple[str, str]] = []
    key: str | None = None
    value = ""
    for raw in text.splitlines():
        line = re.sub(r"/\*.*?\*/", "", raw).rstrip()
        if key is not None and value.count("(") > value.count(")"):
            value += line.strip()
            if value.count("(") <= value.count(")"):
                out.append((key, value))
                key = None
            continue
        m = re.match(r"^\s*([A-Za-z0-9_:^]+)\s*=\s*(.*)$", line)
        if not m:
            continue
        key, value = m.group(1).upper(), m.group(2).strip()
        if value.count("(") <= value.count(")"):
            out.append((key, value))
            key = None
    return out


def parse_pds3_label(text: str) -> CameraModel:
    """Parse the ``GEOMETRIC_CAMERA_MODEL_PARMS`` group of a PDS3 label.

    Parameters
    ----------
    text : str
        The label text (``.LBL`` file or the attached label of an ``.IMG``).

    Returns
    -------
    CameraModel
        With the image size from the ``IMAGE`` object and the instrument and product ids in ``meta``.
    """
    pairs = _odl_assignments(text)
    group: dict[str, str] = {}
    top: dict[str, str] = {}
    image: dict[str, str] = {}
    where: list[str] = []
    for key, value in pairs:
        if key in ("GROUP", "OBJECT"):
            where.append(value.strip().strip('"').upper())
            continue
        if key in ("END_GROUP", "END_OBJECT"):
            if where:
                where.pop()
            continue
        if where and where[-1] == "GEOMETRIC_CAMERA_MODEL_PARMS":
            group[key] = value
        elif where and where[-1] == "IMAGE":
            image[key] = value
        elif not where:
            top[key] = value
    if not group:
        raise CameraModelError("label has no GEOMETRIC_CAMERA_MODEL_PARMS group")
    kind = group.get("MODEL_TYPE", "").strip().strip('"').upper()
    if kind not in _GROUPS:
        raise CameraModelError(f"label camera MODEL_TYPE {kind!r} is not CAHV, CAHVOR or CAHVORE", type=kind)
    n = _GROUPS[kind] + (2 if kind == "CAHVORE" else 0)
    comps: list[list[float]] = []
    for i in range(1, n + 1):
        raw = group.get(f"MODEL_COMPONENT_{i}")
        if raw is None:
            raise CameraModelError(f"label {kind} model lacks MODEL_COMPONENT_{i}", type=kind)
        comps.append(_numbers(raw.strip("()"), f"MODEL_COMPONENT_{i}"))
    frame = group.get("REFERENCE_COORD_SYSTEM_NAME", ROVER_NAV_FRAME).strip('"')
    width = int(image["LINE_SAMPLES"]) if "LINE_SAMPLES" in image else None
    height = int(image["LINES"]) if "LINES" in image else None
    meta = {
        "source": "pds3_label",
        "instrument": top.get("INSTRUMENT_ID", "").strip('"') or None,
        "product_id": top.get("PRODUCT_ID", "").strip('"') or None,
    }
    scalars = [x[0] for x in comps[_GROUPS[kind] :]]
    return _from_components(kind, comps[: _GROUPS[kind]], scalars, width=width, height=height, frame=frame, meta=meta)


def _vector_text(value: Any) -> list[float] | None:
    if value is None or value == "" or value == "UNK":
        return None
    if isinstance(value, str):
        return _numbers(value.strip().strip("()"), "record vector")
    return [float(x) for x in value]


def _float_or_none(value: Any) -> float | None:
    if value is None or value == "" or value == "UNK":
        return None
    try:
        return float(value)
    except (TypeError, ValueError):
        raise CameraModelError(f"expected a number, got {value!r}", value=value) from None


def record_rover_pose(record: dict[str, Any]) -> dict[str, Any]:
    """Where the rover stood for a raw-image API record: site, drive, position and attitude.

    Parameters
    ----------
    record : dict
        A Mars 2020 or MSL raw-image record (``site``, ``drive``, ``extended.xyz`` or ``xyz``,
        ``attitude`` or ``extended.attitude``).

    Returns
    -------
    dict
        ``site`` (int) and ``drive`` (str) when given; ``rover_xyz`` (3 floats, metres, the
        rover frame's origin in the site frame) and ``rover_attitude`` (4 floats, quaternion
        w, x, y, z rotating rover vectors into site axes) when given and well-formed.  Keys that
        the record lacks are left out.
    """
    extended = record.get("extended")
    ext: dict[str, Any] = extended if isinstance(extended, dict) else {}
    out: dict[str, Any] = {}
    site, drive = record.get("site", ext.get("site")), record.get("drive", ext.get("drive"))
    if site not in (None, "", "UNK"):
        try:
            out["site"] = int(site)
        except (TypeError, ValueError):
            pass
    if drive not in (None, "", "UNK"):
        out["drive"] = str(drive).strip()
    for key, names, size in (("rover_xyz", ("xyz",), 3), ("rover_attitude", ("attitude",), 4)):
        for name in names:
            try:
                vec = _vector_text(record.get(name, ext.get(name)))
            except (CameraModelError, TypeError, ValueError):
                vec = None
            if vec is not None and len(vec) == size and all(math.isfinite(v) for v in vec):
                out[key] = vec
    return out


def record_image_size(record: dict[str, Any]) -> tuple[int, int] | None:
    """(width, height) of the product a raw-image API record describes, when it says.

    Mars 2020 records give ``extended.dimension``; MSL records give ``subframe_rect``
    (full-sensor pixels) and ``scale_factor`` (pixel averaging).
    """
    ext = record.get("extended") or {}
    dim = _vector_text(ext.get("dimension")) if isinstance(ext, dict) else None
    if dim is not None and len(dim) == 2:
        return int(dim[0]), int(dim[1])
    rect = _vector_text(record.get("subframe_rect"))
    if rect is not None and len(rect) == 4:
        scale = _float_or_none(record.get("scale_factor")) or 1.0
        return int(round(rect[2] / scale)), int(round(rect[3] / scale))
    return None


def from_api_record(record: dict[str, Any]) -> CameraModel:
    """Build the model of one raw-image API record (Mars 2020 or MSL).

    An MSL record without ``camera_model_component_list`` gets the nominal model of its
    instrument (:func:`nominal_model`, pointed by the record's mast angles), flagged approximate.

    Parameters
    ----------
    record : dict
        One element of the Mars 2020 feed's ``images`` or of MSL's ``items``.

    Returns
    -------
    CameraModel
    """
    cam = record.get("camera")
    holder = cam if isinstance(cam, dict) else record
    text = holder.get("camera_model_component_list")
    instrument = holder.get("instrument") or record.get("instrument")
    size = record_image_size(record)
    meta = {
        "source": "api_record",
        "instrument": instrument,
        "image_id": record.get("imageid"),
        "mission": record.get("mission") or ("m2020" if isinstance(cam, dict) else None),
    }
    if not text:
        ext = record.get("extended") or {}
        az = _float_or_none(ext.get("mast_az", ext.get("mastAz")))
        el = _float_or_none(ext.get("mast_el", ext.get("mastEl")))
        if not instrument or not str(instrument).upper().startswith(("NAV_", "FHAZ_", "RHAZ_")):
            raise CameraModelError(
                f"record {record.get('imageid')!r} carries no camera model and {instrument!r} has no nominal one",
                image_id=record.get("imageid"),
                instrument=instrument,
            )
        model = nominal_model(str(instrument), mast_az_deg=az, mast_el_deg=el)
        if size is not None and (size[0], size[1]) != (model.width, model.height):
            model = model.resized(*size)
        return replace(model, meta={**model.meta, **{k: v for k, v in meta.items() if v is not None}, "nominal": True})
    return parse_component_list(
        text,
        holder.get("camera_model_type"),
        width=None if size is None else size[0],
        height=None if size is None else size[1],
        meta=meta,
    )


def from_dict(data: dict[str, Any]) -> CameraModel:
    """Read our JSON form, or a ``{"type", "components"|"component_list"}`` summary."""
    if "component_list" in data and isinstance(data["component_list"], str):
        return parse_component_list(data["component_list"], data.get("type"))
    comps = data.get("components", data)
    kind = str(data.get("type", comps.get("type", ""))).upper()
    try:
        vectors = {k: comps.get(k.upper()) for k in "cahvore"}
        return CameraModel(
            kind,
            c=vectors["c"],
            a=vectors["a"],
            h=vectors["h"],
            v=vectors["v"],
            o=vectors["o"],
            r=vectors["r"],
            e=vectors["e"],
            mtype=int(comps.get("mtype", 1)),
            mparm=float(comps.get("mparm", 0.0)),
            width=data.get("width"),
            height=data.get("height"),
            frame=str(data.get("frame", ROVER_NAV_FRAME)),
            approximate=bool(data.get("approximate", False)),
            meta=dict(data.get("meta") or {}),
        )
    except (TypeError, ValueError) as exc:
        raise CameraModelError(f"camera model JSON is invalid: {exc}") from None


def load_camera_model(source: str | Path | dict[str, Any]) -> CameraModel:
    """Load a camera model from any of the supported sources (auto-detected).

    Parameters
    ----------
    source : str, Path or dict
        A file path (API record JSON, our model JSON, or a PDS3 label), JSON or label text,
        ``"nominal:<INSTRUMENT>"``, or an already-parsed mapping.

    Returns
    -------
    CameraModel

    Raises
    ------
    CameraModelError
        The source is unreadable, of no known kind, or its model is malformed.
    """
    if isinstance(source, dict):
        return _from_mapping(source)
    # "nominal:NAV_LEFT_B" may arrive as a Path when a CLI option is typed as one.
    if str(source).strip().lower().startswith("nominal:"):
        return nominal_model(str(source).strip().split(":", 1)[1].strip())
    text: str
    if isinstance(source, Path) or (isinstance(source, str) and "\n" not in source and _looks_like_path(source)):
        path = Path(source)
        try:
            text = path.read_text(encoding="utf-8", errors="replace")
        except OSError as exc:
            raise CameraModelError(f"cannot read camera model file {path} ({exc.strerror})", file=str(path)) from None
    else:
        text = str(source)
    stripped = text.lstrip()
    if stripped.startswith("{"):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise CameraModelError(f"camera model JSON does not parse: {exc}") from None
        if not isinstance(data, dict):
            raise CameraModelError("camera model JSON must be an object")
        return _from_mapping(data)
    if "GEOMETRIC_CAMERA_MODEL" in text:
        return parse_pds3_label(text)
    raise CameraModelError("not a camera model: expected an API record, a model JSON or a PDS3 label")


def _looks_like_path(text: str) -> bool:
    return not text.lstrip().startswith(("{", "("))


def _from_mapping(data: dict[str, Any]) -> CameraModel:
    if "camera_model_component_list" in data or isinstance(data.get("camera"), dict) or "imageid" in data:
        return from_api_record(data)
    if data.get("format") == MODEL_FORMAT or "C" in data or "components" in data or "component_list" in data:
        return from_dict(data)
    raise CameraModelError("camera model JSON is neither an API record nor a model (no C/A/H/V)")
