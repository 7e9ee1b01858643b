"""The weights fingerprint in editor / critic cache keys: file contents, hashed once per file version."""
import hashlib
import os

from roboart.core.editors import weights
from roboart.core.editors.weights import file_digest, fingerprint


def _model(root, body: bytes):
    root.mkdir()
    (root / "unet").mkdir()
    (root / "model_index.json").write_text('{"_class_name": "X"}')
    (root / "unet" / "model.safetensors").write_bytes(body)
    return root


def test_same_sizes_different_bytes_differ(tmp_path, monkeypatch):
    monkeypatch.setenv("ROBOART_HASH_CACHE", str(tmp_path / "hashes"))
    base = _model(tmp_path / "base", b"\x00" * 4096)
    tuned = _model(tmp_path / "tuned", b"\x00" * 4095 + b"\x01")  # a fine-tune: same files, same sizes
    copy = _model(tmp_path / "copy", b"\x00" * 4096)
    assert fingerprint(base) != fingerprint(tuned)
    assert fingerprint(base) == fingerprint(copy)  # contents, not where the folder lives


def test_a_file_is_hashed_once_until_it_changes(tmp_path, monkeypatch):
    monkeypatch.setenv("ROBOART_HASH_CACHE", str(tmp_path / "hashes"))
    model = _model(tmp_path / "m", b"abc" * 1000)
    ckpt = model / "unet" / "model.safetensors"
    before = fingerprint(model)
    reads = []
    real_open = open
    monkeypatch.setattr(weights, "open", lambda p, *a: reads.append(p) or real_open(p, *a), raising=False)
    assert fingerprint(model) == before and reads == []  # both files' digests came from the cache
    ckpt.write_bytes(b"abd" * 1000)  # same size, new bytes, new mtime
    st = ckpt.stat()
    os.utime(ckpt, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    after = fingerprint(model)
    assert after != before and [os.path.basename(p) for p in reads] == ["model.safetensors"]
    assert file_digest(ckpt) == hashlib.sha256(b"abd" * 1000).hexdigest()


def test_an_unwritable_cache_only_costs_the_read(tmp_path, monkeypatch):
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("")
    monkeypatch.setenv("ROBOART_HASH_CACHE", str(blocker / "hashes"))
    model = _model(tmp_path / "m", b"xyz")
    assert fingerprint(model) == fingerprint(model)


# --- weights named by a hub id: the local Hugging Face cache only ------------------------------
C1, C2 = "1" * 40, "2" * 40


def _hub(tmp_path, monkeypatch):
    import hf_cache

    cache = tmp_path / "hf"
    monkeypatch.setenv("HF_HUB_CACHE", str(cache))
    src = _model(tmp_path / "src", b"weights")
    hf_cache.put(cache, "org/tiny", src, C1)
    hf_cache.put(cache, "org/tiny", src, C2, ref="v2")
    return cache


def test_a_hub_id_resolves_offline_and_is_fingerprinted_by_its_commit(tmp_path, monkeypatch):
    import pytest

    pytest.importorskip("huggingface_hub")
    from roboart.core.editors.weights import resolve_weights

    cache = _hub(tmp_path, monkeypatch)
    w = resolve_weights("org/tiny", "x", "e.g.")
    assert w.path == cache / "models--org--tiny" / "snapshots" / C1 and w.name == "org/tiny" and w.revision == C1
    assert (w.path / "model_index.json").read_text() == '{"_class_name": "X"}'  # through the blob symlink
    tagged = resolve_weights("org/tiny", "x", "e.g.", revision="v2")
    assert tagged.revision == C2 and resolve_weights("org/tiny", "x", "e.g.", revision=C2).revision == C2
    assert w.fingerprint() != tagged.fingerprint()  # same bytes, another commit
    assert w.fingerprint() == resolve_weights("org/tiny", "x", "e.g.").fingerprint()
    local = resolve_weights(str(tmp_path / "src"), "x", "e.g.")
    assert local.revision is None and local.fingerprint() == fingerprint(tmp_path / "src")  # a folder: its contents


def test_a_local_folder_wins_and_a_missing_id_says_how_to_fetch_it(tmp_path, monkeypatch):
    import pytest

    pytest.importorskip("huggingface_hub")
    from roboart.core.editors.weights import resolve_weights
    from roboart.core.registry import BackendError

    _hub(tmp_path, monkeypatch)
    monkeypatch.chdir(tmp_path)
    _model(tmp_path / "org", b"local").rename(tmp_path / "org2")
    (tmp_path / "org").mkdir()
    (tmp_path / "org2").rename(tmp_path / "org" / "tiny")  # ./org/tiny exists here: the folder, not the hub
    assert resolve_weights("org/tiny", "x", "e.g.").revision is None
    monkeypatch.chdir(tmp_path / "org")
    with pytest.raises(BackendError) as e:
        resolve_weights("org/missing", "diffusers editor", "e.g.")
    msg = str(e.value)
    assert "\n" not in msg and "'org/missing'" in msg and str(tmp_path / "hf") in msg
    assert "hf download org/missing" in msg and "huggingface-cli download org/missing" in msg
    assert "nothing is downloaded" in msg
    with pytest.raises(BackendError, match="at revision 'v9'.*hf download org/tiny --revision v9"):
        resolve_weights("org/tiny", "x", "e.g.", revision="v9")
    with pytest.raises(BackendError, match="weights directory .* not found"):
        resolve_weights("./org/tiny", "x", "e.g.")  # a relative path, not a hub id
    with pytest.raises(BackendError, match="field 'revision' is for a hub id"):
        resolve_weights(str(tmp_path / "src"), "x", "e.g.", revision="main")
