"""Nothing is redone when nothing changed, and the fast paths give the same run as the plain ones.

Timings live in benchmarks/bench_pipeline.py; these tests assert behaviour: the calls made, the
files written, the records added, and equal results with and without worker processes.
"""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline_doubles import FakeCritic, FakeEditor, FakeEmbedder, make_sets, register_doubles, write_config
from roboart.core.config import RunConfig
from roboart.core.run import Run
from roboart.core.runstore import RunStore

register_doubles()
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    return make_sets(tmp_path_factory.mktemp("sets") / "clean")


def _injected(tmp_path, sets, r_nom=0.75):
    config = RunConfig.load(write_config(tmp_path, sets, r_nom=r_nom))
    editor, critic, emb = FakeEditor(), FakeCritic(), FakeEmbedder(batch_size=5)
    pipe = Run(config, RunStore.open(tmp_path / "run"), quiet=True, editor=editor, critic=critic,
                    embedders={"toy": emb}, audit=True)
    return pipe, editor, critic, emb


def test_cached_rerun_calls_no_backend_and_leaves_the_audit_alone(tmp_path, sets):
    first, *_ = _injected(tmp_path, sets)
    res1 = first.run()
    assert first.audit_error is None and first.stats["audit_writes"] == 1
    audit = tmp_path / "run" / "audit.rrd"
    before = (audit.stat().st_mtime_ns, audit.read_bytes())
    counts = first.store.counts()

    again, editor, critic, emb = _injected(tmp_path, sets)
    res2 = again.run()
    assert editor.calls == [] and critic.calls == [] and emb.calls == 0
    assert again.stats["editor_calls"] == again.stats["critic_calls"] == again.stats["embed_calls"] == 0
    assert again.stats["score_calls"] == 0
    # the audit's content key is unchanged: not rewritten, and the run says where it is
    assert again.stats["audit_unchanged"] == 1 and again.stats["audit_writes"] == 0
    assert again.audit_error is None and again.audit_path == audit
    assert (audit.stat().st_mtime_ns, audit.read_bytes()) == before
    # a rerun that changed nothing adds no threshold or prediction row
    after = again.store.counts()
    assert after["thresholds"] == counts["thresholds"] and after["predictions"] == counts["predictions"]
    assert res2 == res1

    # another R_nom: a new threshold, new predictions, so the audit is written again (all of it)
    changed, editor, critic, emb = _injected(tmp_path, sets, r_nom=0.6)
    changed.run()
    assert editor.calls == [] and critic.calls == [] and emb.calls == 0
    assert changed.stats["audit_writes"] == 1 and changed.store.counts()["thresholds"] == counts["thresholds"] + 1
    assert audit.read_bytes() != before[1]


def test_an_override_rewrites_the_audit(tmp_path, sets):
    first, *_ = _injected(tmp_path, sets)
    first.run()
    store = first.store
    oid = store.observation_ids("edit")[0]
    store.set_override(oid, "light_red", "overhead", False, None, "not red enough")
    again, editor, critic, emb = _injected(tmp_path, sets)
    again.run()
    assert editor.calls == [] and critic.calls == []
    assert again.stats["audit_writes"] == 1


def _by_name(tmp_path, sets, workers, run):
    config = RunConfig.load(write_config(tmp_path, sets, n_per_factor=6))
    pipe = Run(config, RunStore.open(tmp_path / run), quiet=True, audit=False, workers=workers)
    return pipe, pipe.run()


def test_worker_processes_edit_and_judge_exactly_as_this_process(tmp_path, sets):
    """Backends named in the config edit and judge on worker processes (one call per cell, the
    candidates encoded there); the run is the same as with everything in this process."""
    pipe2, res2 = _by_name(tmp_path, sets, 2, "pooled")
    pipe1, res1 = _by_name(tmp_path, sets, 1, "plain")
    assert pipe2.edits.fused.plan() is not None and pipe1.edits.fused.plan() is None
    assert pipe2.stats["editor_calls"] == pipe1.stats["editor_calls"] == 2 * 6 * 2
    assert pipe2.stats["critic_calls"] == pipe1.stats["critic_calls"]
    assert res2 == res1
    s1, s2 = pipe1.store, pipe2.store
    for oid in s1.observation_ids("edit"):
        for factor in ("light_red", "mat_blue"):
            for cam in ("overhead", "wrist"):
                assert [b for _, b, _ in s1.candidates(oid, factor, cam)] == [b for _, b, _ in s2.candidates(oid, factor, cam)]
                d1, d2 = s1.critic_decision(oid, factor, cam), s2.critic_decision(oid, factor, cam)
                assert (d1 is None) == (d2 is None)
                if d1 is not None:
                    assert (d1.accepted, d1.best, d1.reasoning, d1.source) == (d2.accepted, d2.best, d2.reasoning, d2.source)
    # and a cached rerun with the pool calls nothing
    again, _ = _by_name(tmp_path, sets, 2, "pooled")
    assert again.stats["editor_calls"] == again.stats["critic_calls"] == again.stats["embed_calls"] == 0


def test_a_cached_run_needs_no_torch(tmp_path):
    """The preflight check and the policies' cache keys of the sample config import no torch (a
    cached run builds no model); the key equals the built embedder's config()."""
    code = f"""
import sys
from roboart.core.config import RunConfig
from roboart.core.run import Run, check_run
from roboart.core.runstore import RunStore
cfg = RunConfig.load({str(ROOT / 'core/data/example_run.toml')!r})
check_run(cfg)
pipe = Run(cfg, RunStore.open({str(tmp_path / 'run')!r}), quiet=True)
keys = [pipe.ctx.policy_key(p.name) for p in cfg.policies]
assert 'torch' not in sys.modules, 'torch imported'
for p, key in zip(cfg.policies, keys):
    assert pipe.ctx.embedder(p.name).config() == key['config']
print('ok')
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().endswith("ok")


def test_wilson_interval_is_scipys_to_the_last_bit():
    from scipy.stats import binomtest

    from roboart.core.predict import NORMAL_QUANTILES, _wilson

    rng = np.random.default_rng(0)
    for level in list(NORMAL_QUANTILES) + [0.93]:
        for n in list(range(1, 40)) + rng.integers(40, 2000, 20).tolist():
            for k in sorted({0, 1, n // 3, n // 2, n - 1, n}):
                if not 0 <= k <= n:
                    continue
                ci = binomtest(k, n).proportion_ci(confidence_level=level, method="wilson")
                want = (0.0 if k == 0 else max(0.0, float(ci.low)), 1.0 if k == n else min(1.0, float(ci.high)))
                assert _wilson(k, n, float(level)) == want, (k, n, level)


def test_predictions_file_is_unchanged_by_a_cached_run(tmp_path, sets):
    first, *_ = _injected(tmp_path, sets)
    first.run()
    path = tmp_path / "run" / "predictions.json"
    text = path.read_text()
    again, *_ = _injected(tmp_path, sets)
    again.run()
    assert path.read_text() == text
    assert json.loads(text)["policies"]["toy"]["factors"]


def _two_step(tmp_path, sets, run, first_batch, seen=None):
    config = RunConfig.load(write_config(tmp_path, sets))
    pipe = Run(config, RunStore.open(tmp_path / run), quiet=True, editor=FakeEditor(), critic=FakeCritic(),
                    embedders={"toy": FakeEmbedder(batch_size=5)}, audit=False, first_batch=first_batch,
                    on_estimate=None if seen is None else (lambda p, f, e: seen.append((p, f, dict(e)))))
    pipe.run(["light_red"])  # S_nom, S_val and a first factor: what a typed prompt is ranked against
    events = []
    res = pipe.run_factor(pipe.library["mat_blue"], on_progress=lambda st, d, t: events.append(st))
    return pipe, res, events


def test_a_preliminary_estimate_comes_first_and_the_final_one_is_unchanged(tmp_path, sets):
    seen = []
    pipe, res, events = _two_step(tmp_path, sets, "progressive", 4, seen)
    assert [(p, f) for p, f, _ in seen] == [("toy", "mat_blue")]
    entry = seen[0][2]
    assert entry["preliminary"] is True and entry["n_edited"] == 4 and 0 < entry["n_kept"] <= 4
    assert entry["ci_low"] <= entry["predicted_success"] <= entry["ci_high"]
    # the estimate came after the first batch's critique and before the rest was edited
    first_estimate = events.index("estimate")
    assert "critique" in events[:first_estimate] and "edit" in events[first_estimate:]
    # the final prediction is the one a run without the estimate makes, and carries no flag
    plain, plain_res, _ = _two_step(tmp_path, sets, "plain", 0)
    assert res == plain_res and "preliminary" not in res["toy"]["factors"]["mat_blue"]
    assert (tmp_path / "progressive" / "predictions.json").read_text() == (tmp_path / "plain" / "predictions.json").read_text()
    assert pipe.stats["estimate_rows"] == entry["n_kept"]


def test_warm_prepares_the_estimator_a_typed_prompt_uses(tmp_path, sets):
    config = RunConfig.load(write_config(tmp_path, sets))
    emb = FakeEmbedder(batch_size=5)
    pipe = Run(config, RunStore.open(tmp_path / "run"), quiet=True, editor=FakeEditor(), critic=FakeCritic(),
                    embedders={"toy": emb}, audit=False, first_batch=4)
    pipe.run(["light_red"])
    assert pipe.estimates._estimators == {}
    pipe.warm()
    det = pipe.estimates._estimators["toy"]
    pipe.run_factor(pipe.library["mat_blue"])
    assert pipe.estimates._estimators["toy"] is det  # fitted once, by warm(): the prompt paid for its edits only
    assert 0 < pipe.stats["estimate_rows"] <= 4


def test_a_cold_run_estimates_once_s_nom_and_s_val_are_embedded(tmp_path, sets):
    """Before any prediction exists (a cold run whose S_nom / S_val were embedded meanwhile), the
    estimate takes R_nom as the final prediction will, and the final predictions are unchanged."""
    seen = []
    config = RunConfig.load(write_config(tmp_path, sets))
    pipe = Run(config, RunStore.open(tmp_path / "a"), quiet=True, editor=FakeEditor(), critic=FakeCritic(),
                    embedders={"toy": FakeEmbedder(batch_size=5)}, audit=False, first_batch=4,
                    on_estimate=lambda p, f, e: seen.append((p, f, e)))
    for set_name in ("nominal", "val"):  # what the embedding thread does while the workers edit
        pipe.embeds.embed_base("toy", set_name, None)
    res = pipe.run()
    assert [f for _, f, _ in seen] == ["light_red", "mat_blue"] and all(e["preliminary"] for *_, e in seen)
    plain = Run(RunConfig.load(write_config(tmp_path, sets)), RunStore.open(tmp_path / "b"), quiet=True,
                     editor=FakeEditor(), critic=FakeCritic(), embedders={"toy": FakeEmbedder(batch_size=5)},
                     audit=False, first_batch=0).run()
    assert res == plain
