"""A small synthetic run store for the dashboard and audit tests (no sample_data needed).

Written through the RunStore API exactly as the pipeline writes it: observations with image
blobs, factors, 4 candidates per observation x camera, critic decisions, embeddings for two
policies, kNN scores (the real scorer), a threshold and predictions, and a truth file.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from roboart.core.critics.base import Decision
from roboart.core.factors import Factor, written_factor
from roboart.core.cachekeys import cache_key
from roboart.core.runstore import RunStore
from roboart.core.scoring import KNNScorer

CAMERAS = ["overhead", "wrist"]
FACTORS = [("light_red", "lighting", 0.2), ("mat_blue", "background", 0.6), ("laptop", "distractor", 1.2)]
POLICIES = ["hybrid", "diffusion"]


def _image(rng: np.random.Generator, size: int = 16) -> np.ndarray:
    return rng.integers(0, 255, (size, size, 3), dtype=np.uint8)


def add_factor_edits(store: RunStore, rng, name: str, category: str, obs: list[str], rejected_every: int = 5,
                     factor: Factor | None = None):
    f = factor or written_factor(name, category, {}, {c: f"make it {name} ({c})" for c in CAMERAS}, f"apply {name}")
    store.save_factor(f)
    kept = []
    for i, o in enumerate(obs):
        ok = True
        for cam in CAMERAS:
            orig = store.observation("edit", o)["images"][cam]
            key = cache_key(obs=o, factor=name, camera=cam, original=orig)
            cands = [(_image(rng), {"strength": float(j)}) for j in range(4)]
            store.save_edit(key, o, name, cam, orig, f.prompt(cam), {"name": "fake"}, 4, 0, cands)
            accepted = i % rejected_every != rejected_every - 1
            dec = Decision(accepted, 1 if accepted else None, f"critic says {'ok' if accepted else 'no'} for {o}")
            store.save_decision(cache_key(edit=key, critic="fake"), key, o, name, cam, dec, {"name": "fake"})
            ok = ok and accepted
        if ok:
            kept.append(o)
    return f, kept


def add_policy_factor(store: RunStore, policy: str, name: str, kept: list[str], shift: float, nominal: np.ndarray,
                      k: int, rng) -> None:
    d = nominal.shape[1]
    emb = (nominal[rng.integers(0, len(nominal), len(kept))] + shift * rng.normal(size=(len(kept), d))).astype(np.float32)
    key = cache_key(policy=policy, set=name, n=len(kept))
    store.save_embeddings(key, policy, {"name": policy}, name, kept, kept, [emb])
    scores = KNNScorer(k=k).fit(nominal).score(emb)
    store.save_scores(cache_key(s=key), policy, name, key, "nom", "knn-cosine", k, None, 0, kept, scores)


def make_synthetic_run(root: Path, n_nom: int = 60, n_val: int = 40, n_edit: int = 20, d: int = 16,
                       seed: int = 0) -> RunStore:
    rng = np.random.default_rng(seed)
    store = RunStore.open(root)
    truth_paths = {}
    for p, sr in zip(POLICIES, (0.7, 0.6)):
        truth = {"nominal": {"success_rate": sr, "trials": 50},
                 "factors": {name: {"success_rate": round(max(0.05, sr - 0.3 * shift), 3), "trials": 50}
                             for name, _c, shift in FACTORS}}
        tp = root / f"truth_{p}.json"
        tp.write_text(json.dumps(truth))
        truth_paths[p] = tp.name  # relative: resolved against the run directory
    # the shape of RunConfig.to_json() (what the pipeline stores)
    store.save_config({"observations": {"nominal": str(root / "src"), "val": str(root / "src"), "edit": None},
                       "policies": [{"name": p, "embedder": "fake", "params": {}, "r_nom": None} for p in POLICIES],
                       "scoring": {"score": "knn-cosine", "k": 3, "n_nom": None, "r_nom": 0.7,
                                   "threshold": "conformal", "seed": 0},
                       "truth": truth_paths})
    for set_name, n in (("nominal", n_nom), ("val", n_val), ("edit", n_edit)):
        rows = []
        for i in range(n):
            imgs = {c: store.put_image(_image(rng)) for c in CAMERAS}
            rows.append((f"{set_name}_{i:03d}", i, imgs, f"fp{set_name}{i}"))
        store.record_observations(set_name, root / "src", rows)
    edit_ids = store.observation_ids("edit")
    kept = {}
    for name, cat, _shift in FACTORS:
        _f, kept[name] = add_factor_edits(store, rng, name, cat, edit_ids)
    for p in POLICIES:
        center = rng.normal(size=d)
        nominal = (center + 0.6 * rng.normal(size=(n_nom, d))).astype(np.float32)
        nom_ids = store.observation_ids("nominal")
        store.save_embeddings(cache_key(policy=p, set="nominal"), p, {"name": p}, "nominal", nom_ids, nom_ids, [nominal])
        val = (center + 0.6 * rng.normal(size=(n_val, d))).astype(np.float32)
        val_ids = store.observation_ids("val")
        vkey = cache_key(policy=p, set="val")
        store.save_embeddings(vkey, p, {"name": p}, "val", val_ids, val_ids, [val])
        vs = KNNScorer(k=3).fit(nominal).score(val)
        store.save_scores(cache_key(s=vkey), p, "val", vkey, "nom", "knn-cosine", 3, None, 0, val_ids, vs)
        for name, _cat, shift in FACTORS:
            add_policy_factor(store, p, name, kept[name], shift, nominal, 3, rng)
        tau = float(np.sort(vs)[int(np.ceil((n_val + 1) * 0.7)) - 1])
        store.add_threshold(p, 0.7, 3, None, "knn-cosine", tau, n_val=n_val, source="pipeline")
    return store


