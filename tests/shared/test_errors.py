"""The error family: one class per code, codes unique, old names never reused, no inline codes."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from shared import errors
from shared.errors import ERROR_CODES, MarsprintError, NoTextureError, PipelineError, StorageError

ROOT = Path(__file__).resolve().parents[2]


def _subclasses(cls: type) -> set[type]:
    found = set()
    for sub in cls.__subclasses__():
        found |= {sub} | _subclasses(sub)
    return found


def test_every_class_names_its_own_unique_code():
    family = {c for c in _subclasses(MarsprintError) if c.__module__ == "shared.errors"}
    assert family == {c for c in ERROR_CODES.values() if c.__module__ == "shared.errors"}
    codes = [c.__dict__["code"] for c in family]
    assert len(codes) == len(set(codes)) == len(family)
    for code, cls in ERROR_CODES.items():
        assert cls.code == code and re.fullmatch(r"[a-z][a-z0-9_]*", code), cls
        assert (cls.__doc__ or "").strip(), f"{cls.__name__} does not say what {code} means"


def test_old_codes_are_never_live_codes():
    old = {name for cls in ERROR_CODES.values() for name in cls.renamed_from}
    assert old, "the renames of 1.1.0 are recorded"
    assert not old & set(ERROR_CODES)


def test_a_second_class_cannot_take_a_code():
    before = dict(ERROR_CODES)
    with pytest.raises(TypeError, match="already used by NoTextureError"):

        class Again(PipelineError):
            """Duplicate."""

            code = "no_texture"

    with pytest.raises(TypeError, match="already used"):

        class Revived(MarsprintError):
            """An old name reused for something else."""

            code = "storage_error"

    with pytest.raises(TypeError, match="must name its own code"):

        class Inherits(StorageError):
            """No code of its own: would silently share its base's."""

    with pytest.raises(TypeError, match="live code"):

        class Steals(MarsprintError):
            """Claims a live code as its old name."""

            code = "brand_new_code"
            renamed_from = ("no_texture",)

    assert ERROR_CODES == before


def test_to_dict_is_json_friendly():
    exc = NoTextureError("flat", shape=(3, 4), path=Path("/x"), nested={"a": (1, 2)})
    assert exc.to_dict() == {
        "code": "no_texture",
        "detail": "flat",
        "fields": {"shape": [3, 4], "path": "/x", "nested": {"a": [1, 2]}},
    }
    assert str(exc) == "no_texture: flat"


def test_no_error_code_is_spelled_inline():
    # Codes are attributes of their class (SomeError.code); a string literal passed as `code=`
    # elsewhere would be a second, unchecked definition.
    inline = re.compile(r"""\bcode\s*=\s*["'][a-z_]+["']""")
    offenders = []
    for path in [*(ROOT / "shared").rglob("*.py"), *(ROOT / "services").rglob("*.py")]:
        if path == Path(errors.__file__):
            continue
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if inline.search(line):
                offenders.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert not offenders, offenders
