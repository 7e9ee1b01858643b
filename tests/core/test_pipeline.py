"""The pipeline on tiny synthetic sets with test doubles: stages, caching, overrides, resume after SIGKILL."""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from pipeline_doubles import (HERE, MALFORMED, RAISE, REJECT, FakeCritic, FakeEditor, FakeEmbedder, make_sets,
                              register_doubles, write_config)
from roboart.core.config import RunConfig
from roboart.core.editors.base import Candidate
from roboart.core.factors import make_factor
from roboart.core.run import PipelineError, Run, derive_seed
from roboart.core.runstore import RunStore

register_doubles()


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    root = tmp_path_factory.mktemp("sets")
    return {"clean": make_sets(root / "clean"),
            "marked": make_sets(root / "marked", markers={1: REJECT, 2: RAISE, 3: MALFORMED})}


def _pipe(tmp_path, sets, kind="clean", run="run", config=None, audit=False, **cfg):
    config = config or RunConfig.load(write_config(tmp_path, sets[kind], **cfg))
    editor, critic, emb = FakeEditor(), FakeCritic(), FakeEmbedder(batch_size=5)
    store = RunStore.open(tmp_path / run)
    pipe = Run(config, store, quiet=True, editor=editor, critic=critic, embedders={"toy": emb}, audit=audit)
    return pipe, editor, critic, emb


def test_run_end_to_end(tmp_path, sets):
    pipe, editor, critic, emb = _pipe(tmp_path, sets, kind="marked", audit=True)
    events = []
    res = pipe.run(on_progress=lambda stage, done, total: events.append((stage, done, total)))
    pred = res["toy"]
    assert set(pred["factors"]) == {"light_red", "mat_blue"}
    n_val = 12
    for name, f in pred["factors"].items():
        # obs 1 rejected, obs 2 (critic raised) and 3 (malformed answer) are critic failures
        assert f["n_kept"] == n_val - 3 and f["n_discarded"] == 3 and f["n_critic_failures"] == 2
        assert f["predicted_success"] == 1 - f["anomaly_rate"]
    assert pred["r_nom"] == 0.75 and pred["k"] == 3 and pred["n_val"] == n_val
    assert pred["ranking"] and set(pred["ranking"]) == set(pred["factors"])
    assert len(editor.calls) == 2 * n_val * 2 and len(critic.calls) == 2 * n_val * 2
    assert pipe.stats["critic_failures"] == 4
    run = tmp_path / "run"
    on_disk = json.loads((run / "predictions.json").read_text())
    assert on_disk["policies"]["toy"] == pred
    assert "light_red" in (run / "report.md").read_text()
    assert {e[0] for e in events} >= {"edit", "embed", "score", "predict"}
    assert ("edit", 2 * n_val, 2 * n_val) in events
    store = pipe.store
    assert store.check_integrity() == []
    d = store.critic_decision(store.observation_ids("edit")[2], "light_red", "overhead")
    assert d.source == "critic-failure" and "timed out" in d.reasoning
    assert store.latest_predictions("toy") == pred
    # originals: the edited set's travel with the run as blobs, S_nom's are read from its folder
    from roboart.core.observations import ObservationSet

    for set_name, path, as_blob in (("edit", sets["marked"]["val"], True),
                                    ("nominal", sets["marked"]["nominal"], False)):
        src = ObservationSet(path)
        np.testing.assert_array_equal(store.original_image(src.ids[3], "wrist", set_name), src[3].images["wrist"])
        assert store.has_blob(store.observation(set_name, src.ids[0])["images"]["overhead"]) is as_blob
    assert store.thresholds("toy")[-1]["tau"] == pytest.approx(pred["tau"])


def test_unchanged_rerun_recomputes_nothing(tmp_path, sets):
    pipe, *_ = _pipe(tmp_path, sets)
    first = pipe.run()
    again, editor, critic, emb = _pipe(tmp_path, sets)
    second = again.run()
    assert editor.calls == [] and critic.calls == [] and emb.calls == 0
    assert again.stats["score_calls"] == 0
    assert second["toy"]["factors"] == first["toy"]["factors"] and second["toy"]["tau"] == first["toy"]["tau"]


def test_a_changed_stage_recomputes_only_what_depends_on_it(tmp_path, sets):
    _pipe(tmp_path, sets)[0].run()
    # another k: no edit, no critique, no embedding; scores only
    pipe, editor, critic, emb = _pipe(tmp_path, sets, extra="")
    cfg = pipe.config
    cfg.scoring.k = 1
    pipe.run()
    assert editor.calls == [] and critic.calls == [] and emb.calls == 0 and pipe.stats["score_calls"] == 3
    # another editor setting: everything downstream of the edits, but not S_nom / S_val embeddings
    pipe, editor, critic, emb = _pipe(tmp_path, sets)
    pipe.ctx._editor = editor = FakeEditor(strength=0.9)
    pipe.run()
    assert len(editor.calls) == 48 and len(critic.calls) == 48
    assert emb.rows == 24  # the two factors' 12 edited observations; nominal and val came from the cache


def test_critic_failures_are_retried_next_run(tmp_path, sets):
    pipe, *_ = _pipe(tmp_path, sets, kind="marked")
    pipe.run()
    again, editor, critic, emb = _pipe(tmp_path, sets, kind="marked")
    again.run()
    assert editor.calls == [] and len(critic.calls) == 4  # only the 2 failures x 2 factors


def test_override_wins_over_the_critic_in_predictions(tmp_path, sets):
    pipe, *_ = _pipe(tmp_path, sets, kind="marked")
    first = pipe.run()["toy"]["factors"]
    before = first["light_red"]
    store = pipe.store
    ids = store.observation_ids("edit")
    rejected, kept = ids[1], ids[0]
    assert store.effective_decision(rejected, "light_red", "overhead").accepted is False
    store.set_override(rejected, "light_red", "overhead", True, 2, "the red light is visible")
    store.set_override(kept, "light_red", "wrist", False, None, "wrist edit is unrealistic")
    store.set_override(ids[4], "light_red", "wrist", False, None, "first thought")
    store.set_override(ids[4], "light_red", "wrist", True, 0, "latest wins")
    assert store.effective_decision(rejected, "light_red", "overhead").source == "human"
    again, editor, critic, emb = _pipe(tmp_path, sets, kind="marked")
    after = again.run()["toy"]["factors"]
    assert editor.calls == []
    assert after["light_red"]["n_kept"] == before["n_kept"]  # +1 accepted, -1 rejected
    asm = again.assembly.assemble(again.store.factor("light_red"))
    kept_idx = {ids[i] for i, _ in asm.kept}
    assert rejected in kept_idx and kept not in kept_idx and ids[4] in kept_idx
    chosen = dict(asm.kept)[1]["overhead"]
    assert chosen == store.candidates(rejected, "light_red", "overhead")[2][1]  # the human's choice
    assert after["mat_blue"] == first["mat_blue"]  # overrides are per factor
    # only the changed observations (the accepted one, and ids[4]'s other wrist candidate) are
    # embedded anew; the others reuse stored rows
    assert emb.rows == 2


def test_seeds_are_deterministic_and_runs_reproducible(tmp_path, sets):
    assert derive_seed(7, "a", "f", "wrist") == derive_seed(7, "a", "f", "wrist")
    assert derive_seed(7, "a", "f", "wrist") != derive_seed(7, "a", "f", "overhead")
    assert derive_seed(7, "a", "f", "wrist") != derive_seed(8, "a", "f", "wrist")
    p1, *_ = _pipe(tmp_path, sets, run="r1")
    p2, *_ = _pipe(tmp_path, sets, run="r2")
    assert p1.run()["toy"] == p2.run()["toy"]
    oid = p1.store.observation_ids("edit")[5]
    assert p1.store.candidates(oid, "mat_blue", "wrist") == p2.store.candidates(oid, "mat_blue", "wrist")


def test_n_per_factor_edits_a_seeded_subset(tmp_path, sets):
    pipe, editor, *_ = _pipe(tmp_path, sets, n_per_factor=5)
    res = pipe.run()
    assert res["toy"]["factors"]["light_red"]["n_kept"] == 5 and len(editor.calls) == 2 * 5 * 2
    five = pipe.sets.edit_indices()
    assert five == sorted(five) and len(set(five)) == 5
    more, editor, *_ = _pipe(tmp_path, sets, n_per_factor=8)
    assert set(five) <= set(more.sets.edit_indices())  # nested: raising n_per_factor reuses the edits made
    more.run()
    assert len(editor.calls) == 2 * 3 * 2


class _FlakyEditor(FakeEditor):
    def edit(self, image, factor, camera, n, seed, instruction=None):
        if factor.name == "mat_blue" and camera == "wrist" and len(self.calls) % 5 == 0:
            self.calls.append(("fail", camera, seed))
            raise ConnectionError("the editing API hung up")
        return super().edit(image, factor, camera, n, seed, instruction)


def test_editor_failures_are_counted_not_fatal(tmp_path, sets):
    pipe, *_ = _pipe(tmp_path, sets)
    pipe.ctx._editor = _FlakyEditor()
    res = pipe.run()["toy"]["factors"]["mat_blue"]
    failed = pipe.stats["edit_failures"]
    assert failed >= 1 and res["n_kept"] == 12 - failed and res["n_discarded"] == failed
    # recorded in the store with their reason (not only on the terminal), counted as "edit failed"
    from roboart.core.fates import edit_fates

    failures = pipe.store.edit_failures("mat_blue")
    assert len(failures) == failed and {c for _o, _f, c in failures} == {"wrist"}
    assert set(failures.values()) == {"ConnectionError: the editing API hung up"}
    wrist = edit_fates(pipe.store)["mat_blue"]["wrist"]
    assert wrist["edit_failed"] == failed and wrist.reasons == {"ConnectionError: the editing API hung up": failed}
    again, editor, *_ = _pipe(tmp_path, sets)
    assert again.run()["toy"]["factors"]["mat_blue"]["n_kept"] == 12
    assert len(editor.calls) == failed  # only the failed edits are retried
    assert again.store.edit_failures("mat_blue") == {}  # retried with success: no longer failed


class _BadEditor(FakeEditor):
    def edit(self, image, factor, camera, n, seed, instruction=None):
        return [Candidate(image[:4])]


def test_malformed_editor_output_is_a_clear_error(tmp_path, sets):
    pipe, *_ = _pipe(tmp_path, sets)
    pipe.ctx._editor = _BadEditor()
    with pytest.raises(PipelineError, match=r"5 edits failed and none succeeded; last: editor 'fake-editor' on "
                                            r".*light_red/\w+: candidate 0 must be a \(16, 16, 3\) uint8 image"):
        pipe.run()
    assert pipe.stats["editor_calls"] == 5 and pipe.store.counts()["edits"] == 0


class _FailsOnMatBlue(FakeEditor):
    def edit(self, image, factor, camera, n, seed, instruction=None):
        if factor.name == "mat_blue":
            raise ValueError("no place for a sprite")
        return super().edit(image, factor, camera, n, seed, instruction)


def test_cached_edits_count_as_success_for_the_failure_guard(tmp_path, sets):
    first, *_ = _pipe(tmp_path, sets)
    first.run(factors=["light_red"])  # every light_red edit is now cached
    again, *_ = _pipe(tmp_path, sets)
    again.ctx._editor = _FailsOnMatBlue()
    res = again.run(factors=["light_red", "mat_blue"])["toy"]["factors"]  # no fresh success, but cache hits
    assert again.stats["edit_successes"] == 0 and again.stats["edit_cache_hits"] > 0
    assert again.stats["edit_failures"] >= 5 and "light_red" in res
    assert res.get("mat_blue", {}).get("n_kept", 0) == 0


def test_factor_without_a_prompt_for_a_camera(tmp_path, sets, caplog):
    """A camera the factor names no prompt for gets its first camera's prompt, with one notice."""
    pipe, *_ = _pipe(tmp_path, sets)
    typed = make_factor({"name": "purple", "category": "background", "params": {"target_color": "purple"},
                         "prompts": {"overhead": "purple mat"}, "instruction": "purple mat"}, ["overhead"])
    with caplog.at_level("WARNING", logger="roboart.pipeline"):
        pipe.run_factor(typed)
    assert [r.getMessage() for r in caplog.records if "no prompt for them" in r.getMessage()][0].startswith(
        "camera(s) wrist:")
    assert pipe.store.factor("purple").prompts == {"overhead": "purple mat", "wrist": "purple mat"}


def test_run_factor_with_a_typed_factor(tmp_path, sets):
    pipe, editor, *_ = _pipe(tmp_path, sets, n_per_factor=4)
    pipe.run(factors=["light_red"])
    typed = make_factor({"name": "light_green_typed", "category": "lighting", "params": {"target_color": "green"},
                         "prompts": {"overhead": "green light", "wrist": "green light"},
                         "instruction": "Green light"}, ["overhead", "wrist"])
    res = pipe.run_factor(typed)["toy"]
    assert set(res["factors"]) == {"light_red", "light_green_typed"}  # earlier factors stay in predictions
    assert pipe.store.factor("light_green_typed").prompts["wrist"] == "green light"
    assert len(editor.calls) == 2 * 4 * 2


def test_rescore_uses_stored_embeddings_only(tmp_path, sets):
    pipe, *_ = _pipe(tmp_path, sets)
    base = pipe.run()["toy"]

    class NoEmbedder(FakeEmbedder):
        def embed(self, observations):
            raise AssertionError("rescore must not embed")

    cfg = RunConfig.from_json(pipe.store.config)
    again = Run(cfg, RunStore.open(tmp_path / "run"), quiet=True, editor=FakeEditor(), critic=FakeCritic(),
                     embedders={"toy": NoEmbedder()})
    low = again.rescore("toy", r_nom=0.3)
    assert low["r_nom"] == 0.3 and low["tau"] <= base["tau"]
    k1 = again.rescore("toy", k=1)
    assert k1["k"] == 1 and k1["r_nom"] == 0.75
    assert [t["r_nom"] for t in again.store.thresholds("toy")][-2:] == [0.3, 0.75]
    assert json.loads((tmp_path / "run" / "predictions.json").read_text())["policies"]["toy"] == k1
    with pytest.raises(PipelineError, match="no stored nominal/val embeddings for policy 'other'"):
        again.rescore("other")


def test_r_nom_from_truth_and_evaluation(tmp_path, sets):
    truth = {"factors": {"nominal": {"success_rate": 0.8, "trials": 50},
                         "light_red": {"success_rate": 0.2, "trials": 20},
                         "mat_blue": {"success_rate": 0.5, "trials": 20}}}
    (tmp_path / "truth.json").write_text(json.dumps(truth))
    path = write_config(tmp_path, sets["clean"], extra='[truth]\ntoy = "truth.json"\n')
    text = path.read_text().replace("r_nom = 0.75", "")
    path.write_text(text)
    pipe, *_ = _pipe(tmp_path, sets, config=RunConfig.load(path))
    pred = pipe.run()["toy"]
    assert pred["r_nom"] == 0.8 and "truth file" in pred["r_nom_source"]
    ev = pred["evaluation"]
    assert set(ev) >= {"spearman", "mean_abs_error"}
    assert "Spearman" in (tmp_path / "run" / "report.md").read_text()


# --- resume after SIGKILL -------------------------------------------------------------------
_CHILD = """
import sys
sys.path.insert(0, {here!r})
from pipeline_doubles import FakeCritic, FakeEditor, FakeEmbedder
from roboart.core.config import RunConfig
from roboart.core.run import Run
from roboart.core.runstore import RunStore
pipe = Run(RunConfig.load({cfg!r}), RunStore.open({run!r}), quiet=True, audit=False,
                editor=FakeEditor(delay={delay}, log={log!r}), critic=FakeCritic(),
                embedders={{"toy": FakeEmbedder()}})
pipe.run()
print("finished")
"""


@pytest.mark.parametrize("delay", [0.05, 0.005])  # killed mostly while editing / mostly while writing
def test_resume_after_sigkill_mid_editing(tmp_path, sets, delay):
    cfg = write_config(tmp_path, sets["clean"])
    run, log = tmp_path / "run", tmp_path / "edits.log"
    code = _CHILD.format(here=str(HERE), cfg=str(cfg), run=str(run), log=str(log), delay=delay)
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if log.exists() and len(log.read_text().splitlines()) >= 8:
            break
        if child.poll() is not None:
            pytest.fail(f"child ended early: {child.communicate()}")
        time.sleep(0.01)
    os.kill(child.pid, signal.SIGKILL)
    child.wait(30)
    assert child.returncode == -signal.SIGKILL
    called_before = len(log.read_text().splitlines())

    store = RunStore.open(run)
    assert store.check_integrity() == []  # no half-written record: every candidate's blob exists and decodes
    rows = store._query("SELECT cache_key, idx, blob FROM candidates")
    for r in rows:
        assert store.load_image(r["blob"]).shape == (16, 16, 3)
    edits = store._query("SELECT factor, camera, seed, n FROM edits")
    assert 1 <= len(edits) <= called_before < 48
    for e in edits:  # every finished edit has all its candidates
        assert len(store._query("SELECT 1 FROM candidates c JOIN edits e ON c.cache_key = e.cache_key "
                                "WHERE e.factor = ? AND e.camera = ? AND e.seed = ?",
                                (e["factor"], e["camera"], e["seed"]))) == e["n"]
    finished = {(e["factor"], e["camera"], e["seed"]) for e in edits}

    pipe, editor, critic, emb = _pipe(tmp_path, sets, config=RunConfig.load(cfg))
    res = pipe.run()
    assert finished.isdisjoint(editor.calls)  # the editor is not called again for a finished edit
    assert len(editor.calls) == 48 - len(finished)
    assert res["toy"]["factors"]["light_red"]["n_kept"] == 12
    assert store.check_integrity() == []


def test_observation_sets_with_different_cameras(tmp_path, sets):
    from roboart.core.observations import Observation, ObservationSet

    one_cam = tmp_path / "one_cam"
    ObservationSet.write(one_cam, [Observation("e", i, {"overhead": np.zeros((16, 16, 3), np.uint8)})
                                   for i in range(3)])
    pipe, editor, *_ = _pipe(tmp_path, {"x": {"nominal": one_cam, "val": sets["clean"]["val"]}}, kind="x")
    with pytest.raises(PipelineError, match=r"different cameras: nominal .*\['overhead'\]; val"):
        pipe.run()
    assert editor.calls == []


def test_a_background_run_while_another_thread_reads_and_overrides(tmp_path, sets):
    import threading

    pipe, editor, *_ = _pipe(tmp_path, sets)
    pipe.ctx._editor = FakeEditor(delay=0.002)
    reader = RunStore.open(tmp_path / "run")  # the dashboard's own handle on the same run
    errors, result = [], {}

    def job():
        try:
            result.update(pipe.run_factor(pipe.library["light_red"]))
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    t = threading.Thread(target=job)
    t.start()
    reads = 0
    while t.is_alive():
        for oid in reader.observation_ids("edit")[:3]:
            for _, blob, _ in reader.candidates(oid, "light_red", "overhead"):
                assert reader.load_image(blob).shape == (16, 16, 3)
            if reader.candidates(oid, "light_red", "wrist"):
                reader.effective_decision(oid, "light_red", "wrist")
                reader.set_override(oid, "light_red", "wrist", False, None, "reviewed while running")
            reads += 1
    t.join()
    assert errors == [] and reads > 0 and "toy" in result
    assert reader.overrides(latest_only=True)


def test_overlapping_nominal_and_val_sets_are_refused(tmp_path, sets):
    from dataclasses import replace

    from pipeline_doubles import make_observations
    from roboart.core.observations import ObservationSet

    # two S_val observations copied into S_nom under other ids: the fingerprint, not the id, finds them
    val = make_observations(12, seed=2, prefix="val")
    nominal = tmp_path / "nominal_with_val"
    ObservationSet.write(nominal, make_observations(24, seed=1, prefix="nom")
                         + [replace(o, id=f"copy-{j}") for j, o in enumerate(val[3:5])])
    pipe, editor, *_ = _pipe(tmp_path, {"x": {"nominal": nominal, "val": sets["clean"]["val"]}}, kind="x")
    with pytest.raises(PipelineError) as err:
        pipe.run()
    msg = str(err.value)
    assert "\n" not in msg and "share 2 of 12" in msg and val[3].id in msg and val[4].id in msg
    assert "pull tau down" in msg
    assert editor.calls == []


TWO_POLICIES = ('[[policies]]\nname = "toy"\nembedder = "fake-embedder"\nparams = { batch_size = 5 }\n\n'
                '[[policies]]\nname = "near"\nembedder = "fake-embedder"\nparams = { batch_size = 5 }\n'
                'k = 1\nn_nom = 6\n')


def test_per_policy_k_and_n_nom_override_scoring(tmp_path, sets):
    config = RunConfig.load(write_config(tmp_path, sets["clean"], policies=TWO_POLICIES))
    from roboart.core.settings import Settings

    def kn(config, policy):
        st = Settings.resolve(config)[policy]
        return st.k, st.n_nom

    assert kn(config, "toy") == (3, None) and kn(config, "near") == (1, 6)
    again = RunConfig.from_json(config.to_json())
    assert kn(again, "near") == (1, 6)
    pipe = Run(config, RunStore.open(tmp_path / "run"), quiet=True, editor=FakeEditor(), critic=FakeCritic(),
                    embedders={"toy": FakeEmbedder(batch_size=5), "near": FakeEmbedder(batch_size=5)})
    res = pipe.run()
    assert (res["toy"]["k"], res["toy"]["n_nom"]) == (3, 24)
    assert (res["near"]["k"], res["near"]["n_nom"]) == (1, 6)
    assert (pipe.store.thresholds("near")[-1]["k"], pipe.store.thresholds("near")[-1]["n_nom"]) == (1, 6)
    rescored = pipe.rescore("near", r_nom=0.5)  # a rescore keeps the policy's own settings
    assert (rescored["k"], rescored["n_nom"]) == (1, 6)


@pytest.mark.parametrize("policy_fields, message", [
    ("k = 0", "config field 'policies[1].k' must be >= 1, got 0"),
    ('n_nom = "all"', "config field 'policies[1].n_nom' must be an integer"),
    ("n_nom = 99", "config field 'policies[1].n_nom' (99) is larger than |S_nom| = 24"),
    ("k = 30", "config field 'policies[1].k' (30) is larger than the 24 nominal observations"),
])
def test_per_policy_detector_settings_name_their_field(tmp_path, sets, policy_fields, message):
    from roboart.core.config import ConfigError
    from roboart.core.stages.preflight import check_run

    text = TWO_POLICIES.replace("k = 1\nn_nom = 6\n", policy_fields + "\n")
    with pytest.raises(ConfigError) as info:
        check_run(RunConfig.load(write_config(tmp_path, sets["clean"], policies=text)),
                  injected=["editor", "critic", "toy", "near"])
    assert message in str(info.value)


def test_a_run_opened_on_a_directory_or_a_store(tmp_path, sets):
    config = RunConfig.load(write_config(tmp_path, sets["clean"]))

    def doubles():
        return dict(editor=FakeEditor(), critic=FakeCritic(), embedders={"toy": FakeEmbedder()}, audit=False)

    run = Run.open(config, tmp_path / "run", quiet=True, **doubles())  # opens the store, close() closes it
    assert set(run.run()) == {"toy"} and run.stats["editor_calls"] > 0
    assert run.audit is False and run.audit_path is None and run.audit_error is None
    run.close()
    store = RunStore.open(tmp_path / "run")
    again = Run.open(config, store, quiet=True, **doubles())
    assert again.store is store and again.run()["toy"]["factors"] and again.stats["editor_calls"] == 0
    again.close()  # a store passed in stays open: its opener closes it
    assert store.factors()
    store.close()
