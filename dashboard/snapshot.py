"""The bundled sample's results, small enough to ship: the dashboard's instant start.

A cold sample run takes minutes on a 2-core CPU (the embedding of S_nom and S_val by both policies
alone takes half a minute), so a fresh checkout's ``roboart dashboard`` seeds its empty sample run
from ``sample_data/sample_run/snapshot.json.gz`` first: per policy the S_val scores, the kept
edits' scores of every factor, the threshold and the predictions, as the pipeline computed them
(tens of kB; no images, no embeddings). The page then shows every factor's predictions at once,
and the background fill computes the rest (edits and critic verdicts for review, embeddings for the
map and the neighbours), replacing the snapshot's records as each factor finishes.

A snapshot is used only for the data and settings it was made from: its fingerprint covers the
settings that decide the numbers (editor, critic, edit, scoring, the policies' detector settings,
the factors' definitions) and the sample's files (the observation sets' index files, the policy
checkpoints, the truth files); any other configuration starts with the fill alone.

    python -m roboart.dashboard.snapshot RUN_DIR [OUT]   # from a finished run of core/data/example_run.toml
"""
from __future__ import annotations

import datetime as _dt
import gzip
import hashlib
import json
import sys
from pathlib import Path
from typing import Any

FORMAT = "roboart-sample-snapshot"
VERSION = 1
SOURCE = "sample snapshot"  # the threshold rows it seeds say so
MAX_SNAPSHOT_BYTES = 16 * 2**20  # the sample's is 30 kB (0.13 MB as JSON); a larger one is not read


def default_path(sample_data: Path) -> Path:
    return Path(sample_data) / "sample_run" / "snapshot.json.gz"


def _path_like(key: str) -> bool:
    return key in ("path", "dir") or key.endswith("_path") or key.endswith("_dir")


def fingerprint(config: Any) -> str:
    """What the snapshot's numbers depend on (see the module docstring), as one hash."""
    from roboart.core.cachekeys import canonical_json

    j = config.to_json()
    settings = {
        "editor": {k: j["editor"].get(k) for k in ("name", "params")},
        "critic": {k: j["critic"].get(k) for k in ("name", "params")},
        "edit": j["edit"], "factors": j["factors"].get("names"),
        "scoring": {k: j["scoring"].get(k) for k in ("score", "k", "n_nom", "r_nom", "threshold", "seed")},
        "policies": [{"name": p["name"], "embedder": p["embedder"], "r_nom": p.get("r_nom"), "k": p.get("k"),
                      "n_nom": p.get("n_nom"),
                      "params": {k: v for k, v in p["params"].items() if not _path_like(k)}} for p in j["policies"]],
    }
    from roboart.core.factors import FactorLibrary

    library = FactorLibrary.load(config.factors.library)  # the factors as the editor and critic see them
    settings["library"] = [f.to_json()
                           for f in (library[n] for n in (config.factors.names or library.names))]
    h = hashlib.sha256(canonical_json(settings).encode())
    files: list[Path] = []
    for s in (config.observations.nominal, config.observations.val, config.observations.edit):
        if isinstance(s, Path):
            files += [s / "manifest.json", s / "observations.jsonl", s / "proprio.npy"]
    for p in config.policies:
        d = p.params.get("path")
        if d and Path(d).is_dir():
            files += sorted(x for x in Path(d).iterdir() if x.is_file())
    files += [Path(t) for _p, t in sorted(config.truth.items())]
    for f in files:
        h.update(f.name.encode() + b"\0")
        h.update(f.read_bytes() if f.is_file() else b"(missing)")
    return h.hexdigest()


def write_snapshot(store: Any, config: Any, out: Path) -> Path:
    """The results of a finished run of ``config`` in ``store`` as a snapshot file at ``out``."""
    policies = {}
    for pc in config.policies:
        p = pc.name
        th = store.thresholds(p)
        pred = store.latest_predictions(p)
        val = store.scores(p, "val")
        if not th or pred is None or val is None:
            raise SystemExit(f"{store.root}: policy {p!r} has no finished predictions; run the config first")
        factors = {}
        for name in pred["factors"]:
            sc = store.scores(p, name)
            ids, scores = sc if sc is not None else ([], [])
            factors[name] = {"ids": list(ids), "scores": [float(x) for x in scores]}
        last = th[-1]
        policies[p] = {"threshold": {k: last.get(k) for k in ("r_nom", "k", "n_nom", "score", "tau", "n_val")}
                       | {"threshold": last.get("threshold") or last.get("method") or "conformal"},
                       "val": {"ids": list(val[0]), "scores": [float(x) for x in val[1]]},
                       "factors": factors, "predictions": pred}
    import roboart

    data = {"format": FORMAT, "version": VERSION, "fingerprint": fingerprint(config),
            "made": {"date": _dt.date.today().isoformat(), "roboart": roboart.__version__},
            "factors": [f.name for f in store.factors()], "policies": policies}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(gzip.compress(json.dumps(data, separators=(",", ":")).encode(), mtime=0))
    return out


def read_snapshot(path: Path) -> dict[str, Any] | None:
    """The snapshot's JSON object, or None for a file that is not one: unreadable, not gzip, not
    JSON, or larger than MAX_SNAPSHOT_BYTES compressed or decompressed (decompression stops there:
    a gzip bomb costs that much memory, not its expanded size)."""
    try:
        if path.stat().st_size > MAX_SNAPSHOT_BYTES:
            return None
        with gzip.open(path, "rb") as fh:
            raw = fh.read(MAX_SNAPSHOT_BYTES + 1)
        if len(raw) > MAX_SNAPSHOT_BYTES:
            return None
        data = json.loads(raw)
    except (OSError, EOFError, ValueError, RecursionError):  # BadGzipFile is an OSError
        return None
    return data if isinstance(data, dict) else None


def seed(store: Any, config: Any, path: Path) -> str | None:
    """Fill an empty run store from the snapshot at ``path``; returns a note for the page, or None
    when nothing was seeded (no snapshot, a store that holds results, another configuration)."""
    if not path.is_file() or store.policies() or store.factors():
        return None
    data = read_snapshot(path)
    if data is None:
        return None
    if data.get("format") != FORMAT or data.get("fingerprint") != fingerprint(config):
        return None
    from roboart.core.factors import FactorLibrary
    from roboart.core.run import Run
    from roboart.core.settings import Settings

    library = FactorLibrary.load(config.factors.library)
    pipe = Run.open(config, store, quiet=True, audit=False)
    store.save_config(config.to_json())
    for name in data["factors"]:
        store.save_factor(library[name])
    key = f"{SOURCE}:{data['fingerprint'][:16]}"
    settings = Settings({})
    for p, d in data["policies"].items():
        t = d["threshold"]
        store.save_scores(f"{key}:{p}:val", p, "val", key, key, t["score"], t["k"], t["n_nom"], config.scoring.seed,
                          d["val"]["ids"], d["val"]["scores"])
        for name, f in d["factors"].items():
            if f["ids"]:
                store.save_scores(f"{key}:{p}:{name}", p, name, key, key, t["score"], t["k"], t["n_nom"],
                                  config.scoring.seed, f["ids"], f["scores"])
        store.add_threshold(p, t["r_nom"], t["k"], t["n_nom"], t["score"], t["tau"], threshold=t["threshold"],
                            n_val=t["n_val"], source=SOURCE)
        pred = dict(d["predictions"])
        if p in pipe.settings:  # the settings the snapshot was scored with, in this checkout's words
            base = pipe.settings[p]
            differ = {n: t[n] for n in ("k", "n_nom", "r_nom") if t[n] != getattr(base, n)}
            st = base.override({n: "the bundled snapshot" for n in differ}, **differ)
            settings = settings.with_policy(st)
            if st.r_nom is not None:  # where R_nom comes from (the truth file's path here)
                pred["r_nom_source"] = st.source("r_nom")
        store.save_predictions(p, pred)
    settings.save(store)
    made = data.get("made") or {}
    return (f"The predictions are the bundled snapshot's (made {made.get('date', '?')}) until the background "
            f"fill recomputes each factor; its edits and verdicts (review), the map and the neighbours appear as "
            f"it goes.")


def main(argv: list[str] | None = None) -> int:
    from roboart.dashboard.sample import example_config_path, sample_data_dir
    from roboart.core.config import RunConfig
    from roboart.core.runstore import RunStore

    args = sys.argv[1:] if argv is None else argv
    if not args:
        print(__doc__.strip().splitlines()[-1].strip())
        return 2
    config = RunConfig.load(example_config_path())
    out = Path(args[1]) if len(args) > 1 else default_path(sample_data_dir())
    store = RunStore.open(args[0])
    try:
        path = write_snapshot(store, config, out)
    finally:
        store.close()
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} kB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
