"""The data model: lossless round trip, lazy loading, and validation errors that name file and field."""
import json

import numpy as np
import pytest

from roboart.core.observations import (Instruction, Observation, ObservationError, ObservationSet,
                                       ObservationSetWriter)


def _obs(i, size=(12, 10), proprio_dtype=np.float64, cams=("overhead", "wrist"), seed=0):
    rng = np.random.default_rng(seed + i)
    images = {c: rng.integers(0, 256, (*size, 3), dtype=np.uint8) for c in cams}
    proprio = None if proprio_dtype is None else rng.normal(size=5).astype(proprio_dtype)
    return Observation(f"e{i // 3}", i % 3, images, proprio,
                       Instruction("overhead", (3.5, 7.25), f"pick block {i}"), {"i": i, "tag": ["a", i]})


def _write(root, n=6, **kw):
    return ObservationSet.write(root, [_obs(i, **kw) for i in range(n)])


@pytest.mark.parametrize("dtype", [np.float64, np.float32, np.int16])
def test_round_trip_is_lossless(tmp_path, dtype):
    originals = [_obs(i, proprio_dtype=dtype) for i in range(5)]
    s = ObservationSet.write(tmp_path / "set", originals)
    assert len(s) == 5 and s.cameras == ["overhead", "wrist"]
    assert s.ids == [o.id for o in originals]
    for a, b in zip(originals, s):
        assert a.id == b.id and a.episode_id == b.episode_id and a.timestep == b.timestep
        for cam in a.images:
            np.testing.assert_array_equal(a.images[cam], b.images[cam])
            assert b.images[cam].dtype == np.uint8
        assert b.proprio.dtype == np.dtype(dtype)  # proprio keeps its dtype exactly
        np.testing.assert_array_equal(a.proprio, b.proprio)
        assert b.instruction == a.instruction
        assert b.metadata == a.metadata
    manifest = json.loads((tmp_path / "set" / "manifest.json").read_text())
    assert manifest["proprio_dtype"] == np.dtype(dtype).name


def test_round_trip_without_proprio_or_instruction(tmp_path):
    o = Observation("ep", 3, {"cam": np.zeros((4, 4, 3), np.uint8)})
    s = ObservationSet.write(tmp_path / "s", [o])
    back = s[0]
    assert back.proprio is None and back.instruction is None and back.id == "ep-t0003"
    assert s.manifest["proprio_dim"] is None


def test_loading_is_lazy(tmp_path, monkeypatch):
    _write(tmp_path / "set", n=9)
    import roboart.core.observations as mod

    decoded = []
    real = mod.load_png
    monkeypatch.setattr(mod, "load_png", lambda p, where: decoded.append(p) or real(p, where))
    s = ObservationSet(tmp_path / "set")
    assert len(s) == 9 and decoded == []  # opening reads the index only
    assert isinstance(s._proprio, np.memmap)  # proprio is memory-mapped, not loaded
    batches = s.batches(4)
    first = next(batches)
    assert len(first) == 4 and len(decoded) == 8  # one batch: 4 observations x 2 cameras
    assert [len(b) for b in batches] == [4, 1]


def test_slicing_and_index_of(tmp_path):
    s = _write(tmp_path / "set", n=6)
    assert [o.id for o in s[2:4]] == s.ids[2:4]
    assert s.index_of(s.ids[4]) == 4
    with pytest.raises(KeyError):
        s.index_of("nope")


def _lines(root):
    return [json.loads(line) for line in (root / "observations.jsonl").read_text().splitlines()]


def _write_lines(root, lines):
    (root / "observations.jsonl").write_text("".join(json.dumps(e) + "\n" for e in lines))


def test_missing_camera_names_file_and_field(tmp_path):
    root = tmp_path / "set"
    _write(root)
    lines = _lines(root)
    del lines[2]["images"]["wrist"]
    _write_lines(root, lines)
    with pytest.raises(ObservationError) as e:
        ObservationSet(root)
    msg = str(e.value)
    assert "observations.jsonl:3" in msg and "'images'" in msg and "wrist" in msg


def test_duplicate_ids_name_file_and_field(tmp_path):
    root = tmp_path / "set"
    _write(root)
    lines = _lines(root)
    lines[3]["id"] = lines[1]["id"]
    _write_lines(root, lines)
    with pytest.raises(ObservationError) as e:
        ObservationSet(root)
    assert "observations.jsonl:4" in str(e.value) and "'id'" in str(e.value) and "duplicate" in str(e.value)


def test_duplicate_ids_refused_on_write(tmp_path):
    w = ObservationSetWriter(tmp_path / "set")
    w.add(_obs(0))
    with pytest.raises(ObservationError, match="duplicate"):
        w.add(_obs(0))


def test_wrong_image_shape_names_file(tmp_path):
    root = tmp_path / "set"
    s = _write(root)
    from PIL import Image

    bad = root / s._entries[1]["images"]["overhead"]
    Image.fromarray(np.zeros((5, 5, 3), np.uint8)).save(bad)
    s = ObservationSet(root)
    with pytest.raises(ObservationError) as e:
        s[1]
    assert str(bad) in str(e.value) and "'overhead'" in str(e.value) and "shape" in str(e.value)


def test_wrong_image_mode_names_file(tmp_path):
    root = tmp_path / "set"
    s = _write(root)
    from PIL import Image

    bad = root / s._entries[0]["images"]["wrist"]
    Image.fromarray(np.zeros((12, 10), np.uint8), mode="L").save(bad)  # grey, not RGB
    with pytest.raises(ObservationError) as e:
        ObservationSet(root)[0]
    assert str(bad) in str(e.value) and "RGB" in str(e.value)


@pytest.mark.parametrize("damage", ["truncate", "garbage", "delete"])
def test_corrupt_or_truncated_png_names_file(tmp_path, damage):
    root = tmp_path / "set"
    s = _write(root)
    bad = root / s._entries[2]["images"]["wrist"]
    data = bad.read_bytes()
    if damage == "truncate":
        bad.write_bytes(data[: len(data) // 2])
    elif damage == "garbage":
        bad.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 50)
    else:
        bad.unlink()
    s = ObservationSet(root)
    s[1]  # other observations still load
    with pytest.raises(ObservationError) as e:
        s[2]
    assert str(bad) in str(e.value) and "'wrist'" in str(e.value)
    with pytest.raises(ObservationError):
        s.validate()


def test_bad_image_arrays_refused(tmp_path):
    with pytest.raises(ObservationError, match="uint8"):
        Observation("e", 0, {"cam": np.zeros((4, 4, 3), np.float32)})
    with pytest.raises(ObservationError, match=r"\(H, W, 3\)"):
        Observation("e", 0, {"cam": np.zeros((4, 4), np.uint8)})
    with pytest.raises(ObservationError, match="proprio"):
        Observation("e", 0, {"cam": np.zeros((4, 4, 3), np.uint8)}, proprio=np.zeros((2, 2)))
    with pytest.raises(ObservationError, match="id"):
        Observation("e/../x", 0, {"cam": np.zeros((4, 4, 3), np.uint8)})


def test_proprio_file_errors(tmp_path):
    root = tmp_path / "set"
    _write(root)
    np.save(root / "proprio.npy", np.zeros((2, 5)))
    with pytest.raises(ObservationError) as e:
        ObservationSet(root)
    assert "proprio.npy" in str(e.value) and "shape" in str(e.value)
    (root / "proprio.npy").unlink()
    with pytest.raises(ObservationError, match="proprio.npy.*missing"):
        ObservationSet(root)


def test_manifest_errors(tmp_path):
    root = tmp_path / "set"
    _write(root)
    m = json.loads((root / "manifest.json").read_text())
    (root / "manifest.json").write_text(json.dumps({**m, "count": 99}))
    with pytest.raises(ObservationError, match="manifest says 99"):
        ObservationSet(root)
    (root / "manifest.json").write_text(json.dumps({**m, "version": 7}))
    with pytest.raises(ObservationError, match="'version'"):
        ObservationSet(root)
    (root / "manifest.json").write_text("{not json")
    with pytest.raises(ObservationError, match="manifest.json"):
        ObservationSet(root)
    with pytest.raises(ObservationError, match="manifest.json is missing"):
        ObservationSet(tmp_path / "nowhere")


def test_writer_refuses_mixed_shapes_and_proprio(tmp_path):
    w = ObservationSetWriter(tmp_path / "a")
    w.add(_obs(0))
    with pytest.raises(ObservationError, match="differ"):
        w.add(_obs(1, size=(8, 8)))
    w = ObservationSetWriter(tmp_path / "b")
    w.add(_obs(0))
    with pytest.raises(ObservationError, match="proprio"):
        w.add(_obs(1, proprio_dtype=None))


def test_with_images_is_an_edited_copy(tmp_path):
    o = _obs(0)
    new = np.full_like(o.images["wrist"], 7)
    e = o.with_images({"wrist": new}, factor="light_red")
    assert e.id == o.id and e.metadata["factor"] == "light_red" and "factor" not in o.metadata
    assert (e.images["wrist"] == 7).all() and e.images["overhead"] is o.images["overhead"]


def test_writer_refuses_mixed_proprio_shape_or_dtype(tmp_path):
    # (a bug fixed here: a different length crashed in np.stack at close with a bare ValueError,
    # and a different dtype was silently upcast, so the round trip was not lossless)
    w = ObservationSetWriter(tmp_path / "a")
    w.add(_obs(0, proprio_dtype=np.float32))
    with pytest.raises(ObservationError, match="observation e0-t0001: field 'proprio'"):
        w.add(_obs(1, proprio_dtype=np.float64))
    bad = _obs(2, proprio_dtype=np.float32)
    bad.proprio = np.zeros(3, np.float32)
    with pytest.raises(ObservationError, match="field 'proprio'"):
        w.add(bad)


@pytest.mark.parametrize("change, match", [
    (lambda m: {**m, "cameras": {"overhead": [12]}}, r"'cameras.overhead' must be \[H, W\]"),
    (lambda m: {**m, "cameras": {"overhead": ["12", 10]}}, r"'cameras.overhead' must be \[H, W\]"),
    (lambda m: {**m, "cameras": {"overhead": [12, 10**9]}}, r"two integers in 1\.\.65535"),
    (lambda m: {**m, "proprio_dim": "5"}, r"'proprio_dim' must be a positive integer"),
])
def test_a_hostile_manifest_is_one_error(tmp_path, change, match):
    root = tmp_path / "set"
    _write(root)
    m = json.loads((root / "manifest.json").read_text())
    (root / "manifest.json").write_text(json.dumps(change(m)))
    with pytest.raises(ObservationError, match=match):
        ObservationSet(root)
    (root / "manifest.json").write_text("[" * 100000 + "]" * 100000)
    with pytest.raises(ObservationError, match="nested too deeply"):
        ObservationSet(root)


@pytest.mark.parametrize("line, match", [("[" * 100000 + "]" * 100000, r"invalid JSON \(nested too deeply\)"),
                                         ("[1, 2]", "must hold a JSON object"),
                                         ('{"id": ["x"], "episode_id": "e", "timestep": 0, "images": {}}',
                                          "field 'id' must be a string")])
def test_a_hostile_index_line_is_one_error(tmp_path, line, match):
    root = tmp_path / "set"
    _write(root)
    (root / "observations.jsonl").write_text((root / "observations.jsonl").read_text() + line + "\n")
    with pytest.raises(ObservationError, match=r"observations\.jsonl:7: " + match):
        ObservationSet(root)


def test_fifos_in_a_set_are_refused_without_blocking(tmp_path):
    import os

    root = tmp_path / "set"
    s = _write(root)
    image = s.image_path(2, "wrist")
    image.unlink()
    os.mkfifo(image)
    with pytest.raises(ObservationError, match="not a regular file"):
        s[2]
    with pytest.raises(ObservationError, match="not a regular file"):
        s.image_bytes(2, "wrist")
    (root / "proprio.npy").unlink()
    os.mkfifo(root / "proprio.npy")
    with pytest.raises(ObservationError, match="proprio.npy: not a regular file"):
        ObservationSet(root)


@pytest.mark.parametrize("camera", ["../x", "a/b", "..", ""])
def test_the_writer_refuses_a_camera_name_that_is_no_file_name(tmp_path, camera):
    w = ObservationSetWriter(tmp_path / "set")
    obs = _obs(0, cams=("overhead",))
    obs.images[camera] = obs.images.pop("overhead")
    with pytest.raises(ObservationError, match="camera name"):
        w.add(obs)
    assert sorted(p.name for p in (tmp_path / "set").rglob("*.png")) == []
