"""A factor's cell keys, encoded part by part, are the keys ``cache_key(**parts)`` gives; the
batched store reads agree with the one-cell reads they replace on the hot path."""
import random

import numpy as np
import pytest

from pipeline_doubles import FakeCritic, FakeEditor, FakeEmbedder, make_sets, register_doubles, write_config
from roboart.core.cachekeys import cache_key, cache_key_encoded, canonical_json, canonical_object
from roboart.core.config import RunConfig
from roboart.core.observations import Instruction
from roboart.core.run import Run, derive_seed
from roboart.core.runstore import RunStore

register_doubles()


def _value(rng: random.Random, depth: int = 0):
    kind = rng.randrange(7 if depth < 3 else 5)
    if kind == 0:
        return rng.randrange(-10**6, 10**6)
    if kind == 1:
        return rng.uniform(-1e3, 1e3)
    if kind == 2:
        return rng.choice(["", "a", "é ü", "\"q\"", "line\nnext", "日本"])
    if kind == 3:
        return rng.choice([None, True, False])
    if kind == 4:
        return np.float32(rng.random())
    if kind == 5:
        return [_value(rng, depth + 1) for _ in range(rng.randrange(4))]
    return {rng.choice("zyxabc") + str(rng.randrange(9)): _value(rng, depth + 1) for _ in range(rng.randrange(4))}


def test_canonical_object_is_canonical_json_of_the_decoded_dict():
    rng = random.Random(0)
    for _ in range(300):
        parts = {rng.choice(["stage", "edit", "Z", "a_b", "ü", "camera"]) + str(rng.randrange(3)): _value(rng)
                 for _ in range(rng.randrange(1, 7))}
        encoded = {k: canonical_json(v) for k, v in parts.items()}
        assert canonical_object(encoded) == canonical_json(parts)
        assert cache_key_encoded(encoded) == cache_key(**parts)


def test_the_edit_seed_is_the_hash_of_the_canonical_json_of_its_parts():
    import hashlib

    for parts in [(7, "a", "f", "wrist"), (0, "ép\"\\1", "日本", "cam 2"), (2**40, "", "x", "y")]:
        h = hashlib.sha256(canonical_json([parts[0], *parts[1:]]).encode()).digest()
        assert derive_seed(*parts) == int.from_bytes(h[:4], "big") & 0x7FFFFFFF


@pytest.fixture
def pipe(tmp_path):
    sets = make_sets(tmp_path / "sets")
    config = RunConfig.load(write_config(tmp_path, sets))
    return Run(config, RunStore.open(tmp_path / "run"), quiet=True, editor=FakeEditor(), critic=FakeCritic(),
                    embedders={"toy": FakeEmbedder()}, audit=False)


def test_cell_keys_are_the_keys_of_the_stage_inputs(pipe):
    s = pipe.sets.observation_set("edit")
    for factor in pipe.sets.selected_factors():
        f = pipe.edits.for_cameras(factor)
        keys = pipe.edits.cell_keys(factor)
        for i in range(len(s.data)):
            for cam in s.data.cameras:
                seed = derive_seed(pipe.config.edit.seed, s.data.ids[i], f.name, cam)
                want = cache_key(stage="edit", original=s.image_hashes[i][cam], prompt=f.prompt(cam),
                                 factor={"name": f.name, "category": f.identity["category"], "params": f.identity["params"]}, camera=cam,
                                 editor=pipe.ctx.editor_config(), n=pipe.config.edit.n_candidates, seed=seed,
                                 instruction=s.data.entry(i).get("instruction"))
                assert keys.edit(i, cam) == pipe.edits.edit_key(factor, i, cam) == (want, seed)
                ins = Instruction.from_json(s.data.entry(i).get("instruction"))
                ctx = pipe.edits.critic_context(f, cam, ins)
                blobs = [f"blob{i}{cam}{j}" for j in range(3)]
                want = cache_key(stage="critique", edit=want, original=s.image_hashes[i][cam], candidates=blobs,
                                 instruction=factor.instruction, critic=pipe.ctx.critic_config(), context=ctx)
                assert keys.critique(i, cam, keys.edit(i, cam)[0], blobs, keys.context_json(i, cam)) == want
                assert pipe.edits.critique_key(factor, i, cam, keys.edit(i, cam)[0], blobs, ctx) == want


def test_batched_reads_agree_with_the_one_cell_reads(pipe):
    pipe.run()
    store, factor = pipe.store, pipe.sets.selected_factors()[0]
    s = pipe.sets.observation_set("edit")
    cells = [(i, cam) for i in pipe.sets.edit_indices() for cam in s.data.cameras]
    records = pipe.edits.cell_records(factor, cells)
    for (i, cam), (key, blobs, verdict) in records.items():
        cands = store.find_edit(key, touch=False)
        assert blobs == [b for _, b, _ in cands]
        ctx = pipe.edits.critic_context(factor, cam, Instruction.from_json(s.data.entry(i).get("instruction")))
        d = store.find_decision(pipe.edits.critique_key(factor, i, cam, key, blobs, ctx), touch=False)
        assert verdict == (d.accepted, d.best, d.source)
    assert store.find_edits(["no such key"]) == {} and store.find_verdicts(["no such key"]) == {}

    # overrides: the latest not undone wins; one made on other candidates does not apply
    (i0, cam0), (i1, cam1) = cells[0], cells[1]
    o0, o1 = s.data.ids[i0], s.data.ids[i1]
    store.set_override(o0, factor.name, cam0, True, 0)
    store.set_override(o0, factor.name, cam0, False, None)
    store.set_override(o1, factor.name, cam1, True, 1)
    store.undo_override(o1, factor.name, cam1)
    effect = store.overrides_in_effect(factor.name)
    assert (o1, cam1) not in effect
    made_on, human = effect[(o0, cam0)]
    assert made_on == records[(i0, cam0)][0]
    assert human == store.override_for(o0, factor.name, cam0, made_on)
    assert store.override_for(o0, factor.name, cam0, "other candidates") is None

    # assembling from the batched reads keeps what the one-cell rule keeps
    asm = pipe.assembly.assemble(factor)
    assert i0 not in [i for i, _ in asm.kept]  # rejected by hand
