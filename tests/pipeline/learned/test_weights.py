from __future__ import annotations

import hashlib
import http.server
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

from services.worker.pipeline.learned import weights
from shared.errors import ExtrasMissingError, InvalidWeightsError, MissingWeightsError
from tests.pipeline.learned.helpers import config_for


@pytest.fixture()
def small_checkpoint(tmp_path: Path) -> Path:
    path = tmp_path / "src" / "tiny.pth"
    path.parent.mkdir()
    torch.save({"module.a.weight": torch.ones(2, 3), "module.b": torch.arange(4)}, path)
    return path


@pytest.fixture()
def http_root(tmp_path: Path) -> Iterator[tuple[str, list[str]]]:
    """A loopback HTTP server over ``tmp_path / 'src'``; yields (base URL, request log)."""
    served = tmp_path / "src"
    served.mkdir(exist_ok=True)
    log: list[str] = []

    class Handler(http.server.SimpleHTTPRequestHandler):
        def __init__(self, *args: object, **kwargs: object) -> None:
            super().__init__(*args, directory=str(served), **kwargs)  # type: ignore[arg-type]

        def log_message(self, format: str, *args: object) -> None:
            log.append(self.path)

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}", log
    finally:
        server.shutdown()
        server.server_close()


def test_path_and_file_url(small_checkpoint: Path, tmp_path: Path) -> None:
    assert weights.resolve_raft_weights(config_for(small_checkpoint, tmp_path)) == small_checkpoint
    assert weights.resolve_raft_weights(config_for(small_checkpoint.as_uri(), tmp_path)) == small_checkpoint


def test_http_url_is_fetched_once(small_checkpoint: Path, tmp_path: Path, http_root: tuple[str, list[str]]) -> None:
    base, log = http_root
    sha = hashlib.sha256(small_checkpoint.read_bytes()).hexdigest()
    settings = config_for(f"{base}/tiny.pth", tmp_path / "cache", raft_weights_sha256=sha)
    first = weights.resolve_raft_weights(settings)
    second = weights.resolve_raft_weights(settings)
    assert first == second == tmp_path / "cache" / "raft" / "tiny.pth"
    assert first.read_bytes() == small_checkpoint.read_bytes()
    assert log == ["/tiny.pth"]


def test_exception_unreachable_url(tmp_path: Path, http_root: tuple[str, list[str]]) -> None:
    base, _ = http_root
    with pytest.raises(MissingWeightsError, match="could not fetch"):
        weights.resolve_raft_weights(config_for(f"{base}/absent.pth", tmp_path))
    assert not list((tmp_path / "raft").glob("*"))  # no partial file left behind


def test_exception_nothing_configured_or_absent(tmp_path: Path) -> None:
    with pytest.raises(MissingWeightsError) as err:
        weights.resolve_raft_weights(config_for(None, tmp_path))
    assert err.value.code == "raft_weights_missing" and "MARSPRINT_RAFT_WEIGHTS" in err.value.detail
    with pytest.raises(MissingWeightsError, match="does not exist"):
        weights.resolve_raft_weights(config_for(tmp_path / "nope.pth", tmp_path))


def test_exception_sha256_mismatch(small_checkpoint: Path, tmp_path: Path) -> None:
    with pytest.raises(InvalidWeightsError) as err:
        weights.resolve_raft_weights(config_for(small_checkpoint, tmp_path, raft_weights_sha256="0" * 64))
    assert err.value.fields["actual_sha256"] == hashlib.sha256(small_checkpoint.read_bytes()).hexdigest()


def test_read_state_dict_unwraps_and_strips(tmp_path: Path) -> None:
    path = tmp_path / "wrapped.tar"
    torch.save({"state_dict": {"module.x.weight": torch.zeros(1)}}, path)
    assert list(weights.read_state_dict(path)) == ["x.weight"]
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(InvalidWeightsError, match="cannot read"):
        weights.read_state_dict(junk)


def test_cached_model_builds_once() -> None:
    calls: list[int] = []

    def build() -> object:
        calls.append(1)
        return object()

    key = ("test", id(calls))
    assert weights.cached_model(key, build) is weights.cached_model(key, build)
    assert calls == [1]


def test_psmnet_weights_missing_names_the_setup_script(tmp_path: Path) -> None:
    with pytest.raises(ExtrasMissingError, match="setup_extras.sh") as err:
        weights.psmnet_weights_path(config_for(None, tmp_path))
    assert isinstance(err.value, MissingWeightsError) and err.value.code == "extras_missing"


def test_psmnet_weights_checked(tmp_path: Path) -> None:
    fake = tmp_path / "psmnet" / weights.PSMNET_FILE
    fake.parent.mkdir()
    fake.write_bytes(b"tampered")
    with pytest.raises(InvalidWeightsError):
        weights.psmnet_weights_path(config_for(None, tmp_path))
