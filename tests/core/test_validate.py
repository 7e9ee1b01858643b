"""The shared value checks: what each accepts, what it says, and that all three configs say it the same way."""
import math

import pytest

from roboart.core.config import ConfigError, RunConfig
from roboart.core.validate import check_int, check_number, check_str, is_int, is_number
from roboart.sim.experiment import ExperimentError, make_config
from roboart.sim.factors import RealisationError, library_from_dict


class Bad(Exception):
    pass


def fail(why):
    return Bad(f"field 'x' {why}")


def test_predicates_never_take_a_bool_for_a_number():
    assert is_int(3) and not is_int(True) and not is_int(3.0)
    assert is_number(3) and is_number(-0.5) and not is_number(False)
    assert not is_number(math.nan) and not is_number(math.inf) and not is_number("1")


def test_check_int():
    assert check_int(0, fail) == 0 and check_int(5, fail, minimum=1) == 5
    with pytest.raises(Bad, match=r"^field 'x' must be an integer, got True$"):
        check_int(True, fail)
    with pytest.raises(Bad, match=r"^field 'x' must be an integer, got '5'$"):
        check_int("5", fail, minimum=1)
    with pytest.raises(Bad, match=r"^field 'x' must be >= 1, got 0$"):
        check_int(0, fail, minimum=1)


def test_check_number_closed_and_open_ends():
    assert check_number(2, fail, 0.0, 2.0) == 2.0 and isinstance(check_number(1, fail), float)
    with pytest.raises(Bad, match=r"^field 'x' must be a number in \[0\.0, 2\.0\], got 2\.5$"):
        check_number(2.5, fail, 0.0, 2.0)
    with pytest.raises(Bad, match=r"^field 'x' must be a number in \(0, 1\), got 1$"):
        check_number(1, fail, 0, 1, open_lo=True, open_hi=True)
    with pytest.raises(Bad, match=r"must be a number in \[0, 1\), got nan"):
        check_number(math.nan, fail, 0, 1, open_hi=True)
    assert check_number(0, fail, 0, 1, open_hi=True) == 0.0


def test_check_str():
    assert check_str("a", fail) == "a" and check_str("b", fail, ("a", "b")) == "b"
    with pytest.raises(Bad, match=r"^field 'x' must be a non-empty string, got ''$"):
        check_str("", fail)
    with pytest.raises(Bad, match=r"^field 'x' must be a non-empty string, got 3$"):
        check_str(3, fail, ("a",))
    with pytest.raises(Bad, match=r"^field 'x' must be one of a, b, got 'c'$"):
        check_str("c", fail, ("a", "b"))


def _run_config(**scoring):
    return RunConfig.from_dict({"observations": {"nominal": "n", "val": "v"},
                                "policies": [{"name": "p", "embedder": "e"}],
                                "scoring": {"r_nom": 0.5, **scoring}}, check_paths=False)


def _realisations(**light):
    return library_from_dict({"scene": {"light": light},
                              "object": [{"name": f"o{i}", "parts": [{"shape": "sphere", "size": [0.02],
                                                                      "color": [1, 0, 0]}]} for i in range(5)]},
                             source="f.toml")


@pytest.mark.parametrize("build, error, message", [
    (lambda: _run_config(k=0), ConfigError, "config field 'scoring.k' must be >= 1, got 0"),
    (lambda: _run_config(score="knn-manhattan"), ConfigError,
     "config field 'scoring.score' must be one of knn-cosine, knn-euclidean, mahalanobis, got 'knn-manhattan'"),
    (lambda: _run_config(r_nom=1.0), ConfigError, "config field 'scoring.r_nom' must be a number in (0, 1), got 1.0"),
    (lambda: _realisations(ambient=5), RealisationError,
     "f.toml: [scene.light]: field 'ambient' must be a number in [0.0, 2.0], got 5"),
    (lambda: make_config("tiny", "out", truth={"episodes": 0}), ExperimentError,
     "experiment config field 'truth.episodes' must be >= 1, got 0"),
    (lambda: make_config("tiny", "out", targeted={"mix": 1.5}), ExperimentError,
     "experiment config field 'targeted.mix' must be a number in (0, 1), got 1.5"),
    (lambda: make_config("tiny", "out", targeted={"schedule": "linear"}), ExperimentError,
     "experiment config field 'targeted.schedule' must be one of constant, cosine, got 'linear'"),
])
def test_every_config_names_its_field_and_says_why_the_same_way(build, error, message):
    with pytest.raises(error) as info:
        build()
    assert str(info.value) == message
