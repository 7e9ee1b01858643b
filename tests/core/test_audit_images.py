"""The audit's images made ahead on worker processes are exactly those the recording shows: after
``prepare`` the recording makes none itself, and it is the same recording."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "dashboard"))
from dash_synthetic import make_synthetic_run  # noqa: E402

import rerun as rr  # noqa: E402
from roboart.core import audit_images  # noqa: E402
from roboart.core.audit import write_run_recording  # noqa: E402
from roboart.core.execution import ProcessExecutor  # noqa: E402


def _cached(store):
    return sorted(p.name for p in (store.root / "audit-cache").glob("*.jpg"))


def _images(path):
    out = {}
    for chunk in rr.chunk.RrdReader(path).stream():
        out.setdefault(str(chunk.entity_path), 0)
        out[str(chunk.entity_path)] += 1
    return out


def test_prepared_images_are_the_recordings_own(tmp_path, monkeypatch):
    made_here = tmp_path / "plain" / "run"
    store = make_synthetic_run(made_here, n_nom=12, n_val=12, n_edit=4)
    obs = store.observation_ids("edit")
    store.set_override(obs[1], "laptop", "wrist", True, 2, "kept by hand")
    store.set_override(obs[2], "laptop", "overhead", False, None, "none of these")
    plain = write_run_recording(store, store.root / "audit.rrd")
    want = _cached(store)
    assert want

    other = make_synthetic_run(tmp_path / "prepared" / "run", n_nom=12, n_val=12, n_edit=4)
    other.set_override(obs[1], "laptop", "wrist", True, 2, "kept by hand")
    other.set_override(obs[2], "laptop", "overhead", False, None, "none of these")
    pool = ProcessExecutor(2)
    try:
        n = audit_images.prepare(other, pool)
    finally:
        pool.discard()
    assert n == len(want) and _cached(other) == want and audit_images.jobs(other) == []

    made = []
    real = audit_images._ensure

    def counting(store, key, make):
        if not audit_images.cache_path(store, key).is_file():
            made.append(key)
        return real(store, key, make)

    monkeypatch.setattr(audit_images, "_ensure", counting)
    prepared = write_run_recording(other, other.root / "audit.rrd")
    assert made == []  # every image the recording shows was made ahead
    assert _images(prepared) == _images(plain)
    for name in want:
        assert (other.root / "audit-cache" / name).read_bytes() == (store.root / "audit-cache" / name).read_bytes()
    store.close()
    other.close()


def test_a_job_that_fails_is_left_to_the_recording(tmp_path):
    store = make_synthetic_run(tmp_path / "run", n_nom=12, n_val=12, n_edit=2)
    assert audit_images.make_job((str(store.root), "thumb", ("0" * 64,), 128)) is False  # no such blob
    assert audit_images.prepare(store, None) == 0 and not (store.root / "audit-cache").exists()
    store.close()


def test_the_fused_edit_makes_the_recordings_images_of_its_cell(tmp_path):
    """A worker's edit + critique (core/stages/fused.py) makes the cell's strip and chosen images
    from the candidates' pixels: the same bytes as made from the stored blobs, nothing left to do."""
    from roboart.core.cachekeys import sha256_bytes
    from roboart.core.critics.heuristic import HeuristicCritic
    from roboart.core.editors.procedural import ProceduralEditor
    from roboart.core.factors import FactorLibrary
    from roboart.core.observations import ObservationSet
    from roboart.core.stages.calls import BackendSpec
    from roboart.core.stages.fused import EditAndJudge

    obs = ObservationSet(Path(__file__).resolve().parents[2] / "sample_data" / "observations" / "val")[3]
    factor = FactorLibrary.load()["laptop"]
    ctx = {"factor": factor.to_json(), "camera": "overhead", "keypoint": obs.instruction.keypoint}
    item = (None, (obs.images["overhead"], factor, "overhead", 4, 11, obs.instruction, factor.instruction, ctx))
    fused = EditAndJudge(BackendSpec(ProceduralEditor), BackendSpec(HeuristicCritic), audit_root=str(tmp_path / "a"))
    edit, encoded, verdict = fused(item)
    assert edit.ok and verdict.ok and verdict.value.accepted
    blobs = [sha256_bytes(b) for b in encoded]
    store = audit_images._Blobs(str(tmp_path / "b"))
    for b in encoded:
        store.put_png_bytes(b)
    audit_images._make_strip(store, blobs, audit_images.THUMB_SIDE)
    for side in (audit_images.CHOSEN_SIDE, audit_images.THUMB_SIDE):
        audit_images._make_thumb(store, blobs[verdict.value.best], side)
    want = {p.name: p.read_bytes() for p in (tmp_path / "b" / "audit-cache").glob("*.jpg")}
    got = {p.name: p.read_bytes() for p in (tmp_path / "a" / "audit-cache").glob("*.jpg")}
    assert len(want) == 3 and got == want
