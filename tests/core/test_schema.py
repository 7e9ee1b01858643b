"""core/schema: every file a user writes is checked by one typed schema; a wrong type, an unknown
field and an out-of-range value each give one line naming the file and the field path."""
import json
import shutil
from pathlib import Path

import pytest

from roboart.core import schema
from roboart.core.config import ConfigError, RunConfig
from roboart.core.factors import FactorError, FactorLibrary
from roboart.core.search.space import ProgramSpace, SearchError
from roboart.sim.experiment.config import ExperimentError, make_config
from roboart.sim.factors import RealisationError, default_realisations_path, load_realisations
from roboart.sim.policies import PolicyError
from roboart.sim.policies.checkpoint import load_model

ROOT = Path(__file__).resolve().parents[2]
RUN = """
[observations]
nominal = "n"
val = "v"
[[policies]]
name = "p"
embedder = "policy"
[scoring]
r_nom = 0.7
"""
LIBRARY = """cameras = ["overhead"]
[[factor]]
name = "f"
category = "lighting"
params = { target_color = "red" }
prompts = { overhead = "Make the light <target color>." }
instruction = "Red light"
"""
SIM_FACTOR = '\n[[factor]]\nname = "bad"\n'


def _run(tmp, text):
    p = tmp / "run.toml"
    p.write_text(text)
    return lambda: RunConfig.load(p, check_paths=False)


def _library(tmp, text):
    p = tmp / "lib.toml"
    p.write_text(text)
    return lambda: FactorLibrary.load(p)


def _space(tmp, text):
    p = tmp / "space.toml"
    p.write_text(text)
    return lambda: ProgramSpace.load(p)


def _sim(tmp, text):
    p = tmp / "factors.toml"
    p.write_text(default_realisations_path().read_text() + text)
    return lambda: load_realisations(p)


def _policy(tmp, config):
    ck = tmp / "ck"
    shutil.copytree(ROOT / "sample_data" / "policies" / "hybrid", ck)
    meta = json.loads((ck / "config.json").read_text())
    meta["config"].update(config)
    (ck / "config.json").write_text(json.dumps(meta))
    return lambda: load_model(ck)


def _experiment(tmp, over):
    return lambda: make_config("tiny", tmp / "out", **over)


CASES = [
    # run config
    (_run, RUN + 'k = "5"\n', ConfigError, "run.toml: config field 'scoring.k' must be an integer, got '5'"),
    (_run, RUN + "kk = 5\n", ConfigError, "run.toml: config field 'scoring.kk' is not a known field"),
    (_run, RUN + "k = 0\n", ConfigError, "run.toml: config field 'scoring.k' must be >= 1, got 0"),
    # factor library
    (_library, LIBRARY + "ops = 5\n", FactorError, "lib.toml: factor 'f': field 'ops' must be a list, got 5"),
    (_library, LIBRARY + "colour = 5\n", FactorError, "lib.toml: factor 'f': field 'colour' is not a known field"),
    (_library, LIBRARY.replace('name = "f"', f'name = "{"f" * 200}"'), FactorError,
     "field 'name' must be a string with length <= 128, got 200 characters"),
    # program space
    (_space, 'hue_step = "x"\n', SearchError, "space.toml: field 'hue_step' must be a number, got 'x'"),
    (_space, "hue_stp = 5\n", SearchError, "space.toml: field 'hue_stp' is not a known field"),
    (_space, "max_ops = 7\n", SearchError, "space.toml: field 'max_ops' must be <= 6, got 7"),
    # sim factor (realisation) file
    (_sim, SIM_FACTOR + 'light = { ambient = "x" }\n', RealisationError,
     "factors.toml: [[factor]] 'bad' light: field 'ambient' must be a number, got 'x'"),
    (_sim, SIM_FACTOR + "shine = 3\n", RealisationError, "factors.toml: [[factor]] 'bad': field 'shine' is not a known field"),
    (_sim, SIM_FACTOR + "camera = { overhead = { blur = 11 } }\n", RealisationError,
     "factors.toml: [[factor]] 'bad' camera overhead: field 'blur' must be a number in [0.0, 10.0], got 11"),
    # sim policy config (a checkpoint's config.json)
    (_policy, {"d_model": "64"}, PolicyError, "config.json: field 'config': field 'd_model' must be an integer, got '64'"),
    (_policy, {"colour": 1}, PolicyError, "config.json: field 'config': field 'colour' is not a known field"),
    (_policy, {"d_model": 10 ** 9}, PolicyError, "config.json: field 'config': field 'd_model' must be <= 8192, got 1000000000"),
    # experiment config
    (_experiment, {"truth": {"episodes": "5"}}, ExperimentError,
     "experiment config field 'truth.episodes' must be an integer, got '5'"),
    (_experiment, {"targeted": {"colour": 1}}, ExperimentError, "experiment config field 'targeted.colour' is not a known field"),
    (_experiment, {"resolution": 8}, ExperimentError, "experiment config field 'resolution' must be >= 16, got 8"),
]


@pytest.mark.parametrize("make, content, error, needle", CASES,
                         ids=[f"{c[0].__name__[1:]}-{i % 3}" for i, c in enumerate(CASES)])
def test_each_file_type_names_the_path_in_one_line(tmp_path, make, content, error, needle):
    with pytest.raises(error) as exc:
        make(tmp_path, content)()
    assert needle in str(exc.value) and "\n" not in str(exc.value), str(exc.value)


def test_every_file_type_has_its_schema_in_the_one_package():
    from roboart.core.schema import experiment, library, run, sim, space
    tables = [run.RunFile, library.LibraryFile, library.FactorTable, space.SpaceFile, sim.RealisationFile,
              sim.PolicyNet, sim.Normalization, experiment.Experiment]
    assert all(issubclass(t, schema.Table) for t in tables)


def test_free_form_values_are_bounded():
    deep: list = []
    for _ in range(40):
        deep = [deep]
    with pytest.raises(ValueError, match="'params.x.*' is nested more than 16 deep"):
        schema.check_tree({"x": deep}, ValueError, "field", "params")
    with pytest.raises(ValueError, match=r"field 'params.y\[1\]' must be a finite number, got inf"):
        schema.check_tree({"y": [1, float("inf")]}, ValueError, "field", "params")
