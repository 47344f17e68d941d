"""The pipeline's import graph: pure stages, a geometry leaf, metrics beside the stages.

A static scan of every ``import`` in ``services/worker/pipeline`` (lazy imports inside
functions and ``TYPE_CHECKING`` blocks included), so the rules hold without importing torch,
Open3D or anything else: the pipeline imports nothing of the worker layer (rover sources,
Celery, the CLI, nor any other module of ``services/worker`` outside the pipeline: decoding
uploads, fetching and leases are the worker layer's), the network (``urllib``, ``http``,
``socket``, ``requests``: weights and rover images are fetched by the worker layer), the API
(FastAPI) or the process settings (``shared.config``); stages do not import the metrics and
metrics do not import stages; ``geometry`` is a leaf; and no module loads the matchers the
default method does not run (``stereo_alternatives``).  The learned matchers' weights module keeps no module-level
mutable state: its network cache is an object the caller owns and passes in.
"""

from __future__ import annotations

import ast
import threading
import types
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PIPELINE = "services.worker.pipeline"

#: What no pipeline module may import: network I/O, the task queue, the web tier, the CLI and
#: the process settings (configuration is passed in as typed parameters).
FORBIDDEN = (
    "services.worker.sources",
    "services.worker.tasks",
    "services.worker.celery_app",
    "services.worker.cli",
    "services.api",
    "celery",
    "fastapi",
    "starlette",
    "shared.config",
    "urllib",
    "http",
    "socket",
    "requests",
)
#: Stage modules and packages (numpy in, numpy out), named relative to the pipeline.
STAGES = (
    "camera",
    "rectify",
    "stereo",
    "stereo_alternatives",
    "stereo_sigma",
    "learned",
    "completion",
    "printable",
    "export",
    "preview",
    "mosaic",
)
#: Entered only for a method other than the default (``JobOptions.stereo``, sgbm-refined): no
#: pipeline module imports it when loaded, so the default job never does (``stereo.match_pair``
#: imports it inside the branch of the other methods).
OFF_DEFAULT_PATH = (f"{PIPELINE}.stereo_alternatives",)
#: What the geometry leaf may import from the project besides itself.
LEAF_ALLOWED = (f"{PIPELINE}.geometry", f"{PIPELINE}.checks", f"{PIPELINE}.types", "shared.errors")


def module_name(path: Path) -> str:
    """Dotted module name of a file under the repository root (a package is its ``__init__``)."""
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_names(source: str, module: str, *, is_package: bool = False) -> set[str]:
    """Every dotted name a module's source imports, wherever the import statement stands.

    ``from a.b import c`` yields ``a.b`` and ``a.b.c`` (``c`` may be a module); relative imports
    are resolved against ``module``.
    """
    names: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                package = module.split(".") if is_package else module.split(".")[:-1]
                package = package[: len(package) - (node.level - 1)]
                base = ".".join([*package, base] if base else package)
            names.add(base)
            names.update(f"{base}.{alias.name}" for alias in node.names)
    return names


def module_level_imports(source: str, module: str, *, is_package: bool = False) -> set[str]:
    """The names a module imports when it is loaded (statements at its top level only)."""
    names: set[str] = set()
    for node in ast.parse(source).body:
        if isinstance(node, ast.Import | ast.ImportFrom):
            names |= imported_names(ast.unparse(node), module, is_package=is_package)
    return names


def within(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def pipeline_modules() -> dict[str, set[str]]:
    out = {}
    for path in sorted((ROOT / "services" / "worker" / "pipeline").rglob("*.py")):
        name = module_name(path)
        out[name] = imported_names(path.read_text(encoding="utf-8"), name, is_package=path.name == "__init__.py")
    return out


MODULES = pipeline_modules()
LOADED = {
    module_name(path): module_level_imports(
        path.read_text(encoding="utf-8"), module_name(path), is_package=path.name == "__init__.py"
    )
    for path in sorted((ROOT / "services" / "worker" / "pipeline").rglob("*.py"))
}


def in_part(module: str, parts: tuple[str, ...]) -> bool:
    return within(module, tuple(f"{PIPELINE}.{p}" for p in parts))


def no_mutable_module_state(module: types.ModuleType) -> list[str]:
    """Names of a module's attributes that are mutable containers, locks or caches (dunders aside)."""
    from services.worker.pipeline.learned.weights import ModelCache

    mutable = (dict, set, list, bytearray, type(threading.Lock()), type(threading.RLock()), ModelCache)
    return sorted(k for k, v in vars(module).items() if not k.startswith("__") and isinstance(v, mutable))


def test_scanner_sees_lazy_relative_and_from_imports() -> None:
    source = (
        "from . import stereo\n"
        "import numpy as np\n"
        "def f():\n"
        "    from services.worker import sources\n"
        "    import shared.config\n"
    )
    names = imported_names(source, f"{PIPELINE}.run")
    assert {f"{PIPELINE}.stereo", "services.worker.sources", "shared.config", "numpy"} <= names
    assert within("services.worker.sources.fetch", FORBIDDEN) and not within("services.worker.sourcesx", FORBIDDEN)
    assert within("urllib.request", FORBIDDEN) and within("http.client", FORBIDDEN)
    # The scan covers the real tree: the stages and the leaf are all there.
    for part in (*STAGES, "geometry", "metrics", "run"):
        assert any(in_part(m, (part,)) for m in MODULES), part


@pytest.mark.parametrize("module", list(MODULES))
def test_pipeline_imports_no_worker_layer_api_or_settings(module: str) -> None:
    assert sorted(n for n in MODULES[module] if within(n, FORBIDDEN)) == []


@pytest.mark.parametrize("module", list(MODULES))
def test_pipeline_imports_nothing_of_the_worker_layer(module: str) -> None:
    # Decoding uploads, fetching, leases and tasks are the worker layer's (services/worker/*.py).
    worker = [n for n in MODULES[module] if within(n, ("services.worker",)) and not within(n, (PIPELINE,))]
    assert sorted(worker) == []


@pytest.mark.parametrize("module", list(LOADED))
def test_no_module_loads_what_the_default_stereo_method_does_not_run(module: str) -> None:
    assert sorted(n for n in LOADED[module] if within(n, OFF_DEFAULT_PATH)) == []
    if module == f"{PIPELINE}.stereo":  # it does import it, lazily
        assert within(f"{PIPELINE}.stereo_alternatives", tuple(MODULES[module]))


@pytest.mark.parametrize("module", [m for m in MODULES if in_part(m, STAGES)])
def test_stages_do_not_import_the_metrics(module: str) -> None:
    assert sorted(n for n in MODULES[module] if in_part(n, ("metrics",))) == []


@pytest.mark.parametrize("module", [m for m in MODULES if in_part(m, ("metrics",))])
def test_metrics_do_not_import_stages_or_the_job(module: str) -> None:
    assert sorted(n for n in MODULES[module] if in_part(n, (*STAGES, "run"))) == []


@pytest.mark.parametrize("module", [m for m in MODULES if in_part(m, ("geometry",))])
def test_geometry_is_a_leaf(module: str) -> None:
    project = [n for n in MODULES[module] if within(n, ("services", "shared", "benchmarks"))]
    assert sorted(n for n in project if not within(n, LEAF_ALLOWED)) == []


def test_learned_weights_module_keeps_no_mutable_state() -> None:
    from services.worker.pipeline.learned import weights

    # The check sees such state: a module holding a dict, a lock and a cache is flagged.
    probe = types.ModuleType("probe")
    for name, value in (("models", {}), ("lock", threading.Lock()), ("cache", weights.ModelCache())):
        setattr(probe, name, value)
    assert no_mutable_module_state(probe) == ["cache", "lock", "models"]
    assert no_mutable_module_state(weights) == []
