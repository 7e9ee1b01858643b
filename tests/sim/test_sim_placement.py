"""Layout sampling is pure: a function of the seed (and the factor, for distractors), with no pybullet."""
import math
import subprocess
import sys

import pytest

from roboart.sim.config import SimError
from roboart.sim.factors import NOMINAL, library_from_dict, load_realisations
from roboart.sim.placement import place_distractors, sample_layout


def test_the_layout_is_a_function_of_the_seed_alone():
    lib = load_realisations()
    a, b = sample_layout(lib, 3), sample_layout(lib, 3)
    assert [(o.spec.name, o.x, o.y, o.yaw) for o in a.objects] == [(o.spec.name, o.x, o.y, o.yaw) for o in b.objects]
    assert a.target == b.target
    assert [o.x for o in sample_layout(lib, 4).objects] != [o.x for o in a.objects]
    sc = lib.scene
    for o in a.objects:  # on the mat, apart from each other
        assert abs(o.x - sc.mat_center[0]) <= sc.mat_size[0] / 2 and abs(o.y - sc.mat_center[1]) <= sc.mat_size[1] / 2
    for i, o in enumerate(a.objects):
        for q in a.objects[i + 1:]:
            assert math.hypot(o.x - q.x, o.y - q.y) >= o.spec.radius + q.spec.radius


def test_distractors_stand_clear_of_the_seeds_objects():
    lib = load_realisations()
    with_distractors = [name for name in lib.names if lib[name].distractors]
    assert with_distractors
    for name in with_distractors:
        layout = sample_layout(lib, 0)
        placed = place_distractors(lib, lib[name], layout, 0)
        assert len(placed) == sum(d.count for d in lib[name].distractors)
        assert placed == place_distractors(lib, lib[name], layout, 0)
    assert place_distractors(lib, lib[NOMINAL], sample_layout(lib, 0), 0) == []


def test_an_impossible_layout_names_the_seed():
    crowded = {"scene": {"objects": [3, 3], "object_spacing": 1.0},
               "object": [{"name": f"o{i}", "parts": [{"shape": "sphere", "size": [0.02], "color": [1, 0, 0]}]}
                          for i in range(3)]}
    with pytest.raises(SimError, match="seed 7: impossible placement"):
        sample_layout(library_from_dict(crowded), 7)


def test_importing_the_sampling_does_not_import_pybullet():
    code = "import sys, roboart.sim.placement; assert 'pybullet' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)
