"""Where the learned matchers' weights come from: paths, file:// and http(s):// URLs, hashes, bundled PSMNet."""

from __future__ import annotations

import hashlib
import http.server
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

from services.worker import weights
from shared.errors import ExtrasMissingError, InvalidWeightsError, MissingWeightsError


@pytest.fixture(autouse=True)
def _fresh_memo() -> Iterator[None]:
    """No verified-hash memo leaks between tests."""
    weights.VERIFIED.clear()
    yield
    weights.VERIFIED.clear()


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


def test_path_and_file_url(small_checkpoint: Path) -> None:
    assert weights.resolve_raft_weights(str(small_checkpoint)) == small_checkpoint
    assert weights.resolve_raft_weights(small_checkpoint.as_uri()) == small_checkpoint


def test_http_url_is_fetched_once(small_checkpoint: Path, tmp_path: Path, http_root: tuple[str, list[str]]) -> None:
    base, log = http_root
    sha = hashlib.sha256(small_checkpoint.read_bytes()).hexdigest()
    first = weights.resolve_raft_weights(f"{base}/tiny.pth", sha256=sha, weights_dir=tmp_path / "cache")
    second = weights.resolve_raft_weights(f"{base}/tiny.pth", sha256=sha, weights_dir=tmp_path / "cache")
    assert first == second == tmp_path / "cache" / "raft" / "tiny.pth"
    assert first.read_bytes() == small_checkpoint.read_bytes()
    assert log == ["/tiny.pth"]


def test_exception_unreachable_url(tmp_path: Path, http_root: tuple[str, list[str]]) -> None:
    base, _ = http_root
    with pytest.raises(MissingWeightsError, match="could not fetch"):
        weights.resolve_raft_weights(f"{base}/absent.pth", weights_dir=tmp_path)
    assert not list((tmp_path / "raft").glob("*"))  # no partial file left behind
    with pytest.raises(MissingWeightsError, match="needs a weights directory"):
        weights.resolve_raft_weights(f"{base}/absent.pth")


def test_exception_nothing_configured_or_absent(tmp_path: Path) -> None:
    with pytest.raises(MissingWeightsError) as err:
        weights.resolve_raft_weights(None)
    assert err.value.code == "raft_weights_missing" and "MARSPRINT_RAFT_WEIGHTS" in err.value.detail
    with pytest.raises(MissingWeightsError, match="does not exist"):
        weights.resolve_raft_weights(str(tmp_path / "nope.pth"))


def test_exception_sha256_mismatch(small_checkpoint: Path) -> None:
    with pytest.raises(InvalidWeightsError) as err:
        weights.resolve_raft_weights(str(small_checkpoint), sha256="0" * 64)
    assert err.value.fields["actual_sha256"] == hashlib.sha256(small_checkpoint.read_bytes()).hexdigest()


def test_a_checked_hash_is_remembered_by_the_memo_it_is_given(small_checkpoint: Path) -> None:
    sha = hashlib.sha256(small_checkpoint.read_bytes()).hexdigest()
    memo = weights.VerifiedHashes()
    weights.verify_sha256(small_checkpoint, sha, memo=memo)
    assert (str(small_checkpoint.resolve()), sha) in memo
    assert (str(small_checkpoint.resolve()), sha) not in weights.VERIFIED
    small_checkpoint.write_bytes(b"changed after the check")
    weights.verify_sha256(small_checkpoint, sha, memo=memo)  # remembered: not hashed again
    with pytest.raises(InvalidWeightsError):
        weights.verify_sha256(small_checkpoint, sha, memo=None)


def test_psmnet_weights_missing_names_the_setup_script(tmp_path: Path) -> None:
    for weights_dir in (tmp_path, None):
        with pytest.raises(ExtrasMissingError) as err:
            weights.psmnet_weights_path(weights_dir)
        assert isinstance(err.value, MissingWeightsError) and err.value.code == "extras_missing"
    with pytest.raises(ExtrasMissingError, match="setup_extras.sh"):
        weights.psmnet_weights_path(tmp_path)


def test_psmnet_weights_checked(tmp_path: Path) -> None:
    fake = tmp_path / "psmnet" / weights.PSMNET_FILE
    fake.parent.mkdir()
    fake.write_bytes(b"tampered")
    with pytest.raises(InvalidWeightsError):
        weights.psmnet_weights_path(tmp_path)
