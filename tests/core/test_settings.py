"""One resolved Settings per run: k, |S_nom|, R_nom, index and threshold per policy, each with where it
came from, resolved once (core/settings.py) and read, never re-resolved, downstream."""
import json

import numpy as np
import pytest

from pipeline_doubles import FakeCritic, FakeEditor, FakeEmbedder, make_sets, register_doubles, write_config
from roboart.core.config import ConfigError, RunConfig
from roboart.core.run import Run
from roboart.core.runstore import RunStore
from roboart.core.settings import PolicySettings, Settings, check_r_nom

register_doubles()

TWO = ('[[policies]]\nname = "toy"\nembedder = "fake-embedder"\nparams = { batch_size = 5 }\n\n'
       '[[policies]]\nname = "near"\nembedder = "fake-embedder"\nparams = { batch_size = 5 }\n'
       'k = 1\nn_nom = 6\nr_nom = 0.55\nindex = "exact"\n')


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    return make_sets(tmp_path_factory.mktemp("sets") / "clean")


def test_each_value_names_where_it_came_from(tmp_path, sets):
    config = RunConfig.load(write_config(tmp_path, sets, policies=TWO))
    s = Settings.resolve(config)
    toy, near = s["toy"], s["near"]
    assert (toy.k, toy.n_nom, toy.r_nom, toy.index) == (3, None, 0.75, "auto")
    assert toy.sources["k"] == "config scoring.k" and toy.sources["r_nom"] == "config scoring.r_nom"
    assert toy.sources["n_nom"] == "default scoring.n_nom" and toy.sources["index"] == "default scoring.index"
    assert (near.k, near.n_nom, near.r_nom, near.index) == (1, 6, 0.55, "exact")
    assert near.sources["k"] == "config policies[1].k" and near.sources["r_nom"] == "config policies.r_nom"
    assert near.sources["index"] == "config policies[1].index"
    assert Settings.from_json(json.loads(json.dumps(s.to_json()))) == s  # what the run stores reads back equal


def test_r_nom_from_the_truth_file_or_why_not(tmp_path, sets):
    truth = tmp_path / "truth.json"
    truth.write_text(json.dumps({"nominal": {"success_rate": 0.62, "trials": 50}, "factors": {}}))
    path = write_config(tmp_path, sets)
    path.write_text(path.read_text().replace("r_nom = 0.75", "") + f'\n[truth]\ntoy = "{truth}"\n')
    st = Settings.resolve(RunConfig.load(path))["toy"]
    assert (st.r_nom, st.source("r_nom")) == (0.62, f"truth file {truth}") and st.r_nom_error is None
    truth.write_text(json.dumps({"factors": {}}))
    st = Settings.resolve(RunConfig.load(path))["toy"]
    assert st.r_nom is None and "nominal.success_rate" in st.r_nom_error
    with pytest.raises(ConfigError, match="nominal.success_rate"):
        st.require_r_nom()
    truth.unlink()
    assert Settings.resolve(RunConfig.load(path, check_paths=False))["toy"].r_nom_error.endswith("truth file not found")


@pytest.mark.parametrize("values, message", [
    ({"k": 0}, "rescore --k must be >= 1, got 0"),
    ({"n_nom": 0}, "rescore --n-nom must be >= 1, got 0"),
    ({"r_nom": 1.5}, "rescore --r-nom must be a number in (0, 1), got 1.5"),
])
def test_an_override_is_checked_once_and_blames_its_flag(values, message):
    st = PolicySettings("p", "knn-cosine", 3, None, 0.7, "conformal", 0, sources={"k": "config scoring.k"})
    flags = {"k": "rescore --k", "n_nom": "rescore --n-nom", "r_nom": "rescore --r-nom"}
    with pytest.raises(ConfigError) as info:
        st.override(flags, **values)
    assert str(info.value) == message
    got = st.override(flags, k=7, r_nom=0.61)
    assert (got.k, got.r_nom, got.source("k"), got.source("r_nom")) == (7, 0.61, "rescore --k", "rescore --r-nom")
    with pytest.raises(ConfigError, match=r"--r-nom must be a number in \(0, 1\), got 'x'"):
        check_r_nom("x", "--r-nom")


def test_rescore_from_the_cli_names_the_flag_not_the_config_field(tmp_path, sets, capsys):
    from roboart.cli import main

    config = RunConfig.load(write_config(tmp_path, sets))
    store = RunStore.open(tmp_path / "run")
    Run(config, store, quiet=True, editor=FakeEditor(), critic=FakeCritic(),
             embedders={"toy": FakeEmbedder(batch_size=5)}, audit=False).run(["mat_blue"])
    store.close()
    assert main(["rescore", str(tmp_path / "run"), "--k", "0", "-q"]) == 2
    err = capsys.readouterr().err
    assert "rescore --k must be >= 1, got 0" in err and "scoring.k" not in err


def test_k_travels_config_settings_detector_store_dashboard_unresolved(tmp_path, sets, monkeypatch):
    """config -> Settings (once) -> Detector -> the run's stored settings -> the dashboard, which
    shows the stored values (here made unusual: k = 7, R_nom = 0.61) and resolves nothing."""
    from roboart.dashboard.model import DashboardModel

    built = []
    detector = PolicySettings.detector
    monkeypatch.setattr(PolicySettings, "detector", lambda self, *a, **kw: built.append(self) or detector(self, *a, **kw))
    resolved = []
    resolve = Settings.resolve.__func__
    monkeypatch.setattr(Settings, "resolve", classmethod(lambda cls, *a, **kw: resolved.append(1) or resolve(cls, *a, **kw)))

    config = RunConfig.load(write_config(tmp_path, sets))
    store = RunStore.open(tmp_path / "run")
    pipe = Run(config, store, quiet=True, editor=FakeEditor(), critic=FakeCritic(),
                    embedders={"toy": FakeEmbedder(batch_size=5)}, audit=False)
    pred = pipe.run(["mat_blue", "light_red"])["toy"]
    assert len(resolved) == 1  # once per run: the preflight checks and the scoring read the same
    assert [s.k for s in built] == [3] and built[0] is pipe.settings["toy"]  # the Detector came from them
    assert pred["k"] == 3 and store.thresholds("toy")[-1]["k"] == 3
    stored = Settings.load(store)
    assert stored["toy"] == pipe.settings["toy"] and stored["toy"].source("k") == "config scoring.k"

    # the stored settings are the dashboard's: unusual values show up unchanged, with their sources
    unusual = stored["toy"].override({"k": "a test's --k", "r_nom": "a test's --r-nom"}, k=7, r_nom=0.61)
    stored.with_policy(unusual).save(store)
    resolved.clear()
    m = DashboardModel(store, audit=False)
    data, th = m.policies["toy"], m.threshold
    assert not resolved  # nothing re-resolved from the config
    assert (data.k, data.r_nom, data.r_nom_source) == (7, 0.61, "a test's --r-nom")
    assert data.settings == unusual and th.r_nom == 0.61
    # the neighbours use the run's fitted scorer with the stored k
    obs = data.factors["mat_blue"].obs_ids[0]
    nb = m.neighbours(factor="mat_blue", obs_id=obs)
    assert len(nb["ids"]) == 7
    emb = data.embedding("mat_blue", obs)
    want = unusual.detector().fit(data.nominal_embeddings).score_samples(emb[None])[0]
    from roboart.dashboard.embedding_map import score_of

    assert score_of(data, emb) == pytest.approx(want)
    assert np.mean(nb["distances"]) == pytest.approx(want, abs=1e-6)
