"""Edit programs realised in the cell: each op maps to its realisation fields, the file written
loads with the cell's own reader (the default scene and objects, verbatim) and renders, and what
the cell cannot realise is refused in one line naming the op and field."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from roboart.core.factors import FactorLibrary
from roboart.core.programs import Program
from roboart.core.search import ProgramSpace
from roboart.sim.factors import load_realisations
from roboart.sim.program_realise import (ProgramRealiseError, placement_failure, realisation_library,
                                         realise_program, write_realisations, zoom_to_offset)

DEFAULT = load_realisations(None)
NEW_LIBRARY = str(Path(__file__).resolve().parents[2] / "core" / "data" / "factors_new.toml")


def _real(ops, name="f"):
    return realise_program(Program.from_json(ops), name)


def test_a_coloured_light_is_the_papers_side_light():
    got = _real([{"op": "relight", "color": "red"}])["light"]
    paper = DEFAULT["light_red"].light
    assert got["direction"] == list(paper.direction) and got["ambient"] == paper.ambient
    assert got["diffuse"] == paper.diffuse and got["color"][0] == pytest.approx(paper.color[0])
    assert got["color"][1] < 0.6 and got["color"][2] < 0.6


def test_intensity_and_temperature_scale_the_light():
    dim = _real([{"op": "relight", "intensity": 0.45}])["light"]
    real = DEFAULT["light_dim"].light
    assert dim["color"] == [1.0, 1.0, 1.0]
    assert (dim["ambient"], dim["diffuse"]) == pytest.approx((real.ambient, real.diffuse))
    warm = _real([{"op": "relight", "temperature": 2700, "intensity": 1.3}])["light"]
    assert warm["color"][0] > 1.2 > 1.0 > warm["color"][2] and warm["ambient"] == pytest.approx(0.78)


def test_surfaces_take_colour_or_pattern_with_a_period_in_metres():
    assert _real([{"op": "resurface", "color": "blue"}])["mat"] == {"color": [round(30 / 255, 4), round(70 / 255, 4),
                                                                             round(220 / 255, 4)]}
    checker = _real(FactorLibrary.load(NEW_LIBRARY)["mat_checker"].program.to_json())["mat"]
    assert checker["pattern"] == "checker" and checker["scale"] == pytest.approx(DEFAULT["mat_checker"].mat.scale)
    table = _real([{"op": "resurface", "surface": "table", "pattern": "stripes", "colors": ["blue", "white"], "scale": 0.1}])
    assert table["table"]["scale"] == pytest.approx(0.1)  # 0.1 of the table's 1 m width


def test_objects_and_people_become_counted_distractors_where_the_image_puts_them():
    [cups] = _real([{"op": "add_object", "target_object": "cup", "count": 3, "placement": "on_mat"}])["distractor"]
    assert cups["region"] == "on_mat" and cups["count"] == 3 and cups["parts"][0]["color"] == [0.9608] * 3
    [left] = _real([{"op": "add_object", "target_object": "trash can", "placement": "left"}])["distractor"]
    assert left["region"] == "mat_edge" and left["edges"] == ["right"]  # image left = the cell's -y edge
    [big] = _real([{"op": "add_object", "target_object": "ball", "size": "large", "color": "green"}])["distractor"]
    assert big["parts"][0]["size"] == [0.07] and big["edges"] == ["left", "right", "back"]
    [people] = _real([{"op": "add_person", "count": 2, "color": "green"}])["distractor"]
    assert people["count"] == 2 and set(people["edges"]) == {"back", "left", "right"}
    assert people["parts"][2]["color"] == [round(30 / 255, 4), round(180 / 255, 4), round(40 / 255, 4)]


def test_zoom_is_a_table_height_and_shift_a_camera_move():
    assert zoom_to_offset(1.0) == 0.0 and zoom_to_offset(0.87) < -0.1 < 0 < 0.1 < zoom_to_offset(1.15)
    offs = [zoom_to_offset(z) for z in np.linspace(0.8, 1.25, 10)]
    assert offs == sorted(offs)
    assert zoom_to_offset(1.15, "paper") == pytest.approx(0.06)
    assert _real([{"op": "geometry", "zoom": 0.87}])["table"] == {"height_offset": zoom_to_offset(0.87)}
    shift = _real([{"op": "geometry", "shift": [-0.1, 0.0], "center": "image", "cameras": ["overhead"]}])
    eye = shift["camera"]["overhead"]["eye_offset"]
    assert eye[1] == pytest.approx(0.0885, abs=1e-3) and eye[0] == 0  # the scene left: the camera to +y
    fov = _real([{"op": "geometry", "zoom": 1.2, "center": "image"}])["camera"]
    half = np.radians(55 / 2)  # the overhead camera's field of view: tan(half) / zoom
    assert fov["overhead"]["fov_scale"] == pytest.approx(2 * np.arctan(np.tan(half) / 1.2) / (2 * half), abs=1e-4)
    assert fov["wrist"]["fov_scale"] < 1


@pytest.mark.parametrize("ops,needle", [
    ([{"op": "camera", "haze": 0.4}], "op #0 'camera': field 'haze' has no realisation"),
    ([{"op": "geometry", "rotate": 5}], "field 'rotate' has no realisation"),
    ([{"op": "resurface", "pattern": "image", "texture": "t.png"}], "field 'texture'"),
    ([{"op": "geometry", "zoom": 2.5}], "field 'zoom': zoom 2.5 is outside the calibrated range"),
])
def test_what_the_cell_cannot_realise_is_one_line(ops, needle):
    with pytest.raises(ProgramRealiseError) as exc:
        _real(ops, "bad")
    assert needle in str(exc.value) and "factor 'bad'" in str(exc.value) and "\n" not in str(exc.value)


def test_the_written_file_loads_with_the_default_scene_and_renders(tmp_path):
    progs = {f"lib_{f.name}": f.program for lib in (None, NEW_LIBRARY) for f in FactorLibrary.load(lib)}
    space, rng = ProgramSpace(), np.random.default_rng(0)
    for i in range(12):
        p = space.random_program(rng)
        try:
            realise_program(p, "probe")
        except ProgramRealiseError:
            continue
        progs[f"rand_{i}"] = p
    lib = write_realisations(tmp_path / "factors.toml", progs)
    again = load_realisations(tmp_path / "factors.toml")
    assert set(progs) <= set(again.names) and again.scene == DEFAULT.scene and again.objects == DEFAULT.objects
    assert again["lib_table_height"].table_height_offset > 0 > again["lib_table_lower"].table_height_offset
    assert again["lib_cups_three"].distractors[0].count == 3
    assert placement_failure(lib, "lib_cups_three", range(200000, 200005)) is None
    pytest.importorskip("pybullet")
    from roboart.sim.config import CellConfig
    from roboart.sim.scene import Cell

    with Cell(CellConfig(resolution=48), again) as cell:
        nominal = cell.reset("nominal", 3).images["overhead"].astype(int)
        for name in ("lib_light_red", "lib_cups_three", "lib_table_lower"):
            img = cell.reset(name, 3).images["overhead"].astype(int)
            assert (np.abs(img - nominal).max(-1) > 30).sum() > 10, name  # pixels that changed visibly


def test_distractors_that_do_not_fit_are_named():
    lib = realisation_library({"many": [{"op": "add_object", "target_object": "ball", "size": "large", "count": 4,
                                         "placement": "on_mat"}]})
    why = placement_failure(lib, "many", range(200000, 200003))
    assert why is not None and why.startswith("seed 200000: ") and "impossible placement" in why


def test_roboart_sim_realise_writes_a_file_rollout_reads(tmp_path, capsys):
    from roboart.cli import main

    out = tmp_path / "new.toml"
    assert main(["sim", "realise", "--library", NEW_LIBRARY, "--out", str(out), "--quiet"]) == 0
    lib = load_realisations(out)
    assert lib["light_dim"].light.diffuse == DEFAULT["light_dim"].light.diffuse  # 0.45 x the nominal 0.4
    assert lib["cups_three"].distractors[0].count == 3
    assert main(["sim", "realise", "--library", NEW_LIBRARY, "--factor", "nope", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("roboart: error: unknown factor(s) nope") and "\n" not in err


def test_the_library_built_from_programs_equals_its_written_file(tmp_path):
    """realisation_library builds the cell's realisations from the programs directly (no TOML text
    read back); the file write_realisations writes loads to the very same realisations."""
    progs = {"warm": [{"op": "relight", "temperature": 2700, "intensity": 1.3}],
             "stripes": [{"op": "resurface", "surface": "table", "pattern": "stripes", "colors": ["blue", "white"],
                          "scale": 0.1}],
             "cups": [{"op": "add_object", "target_object": "cup", "count": 3, "placement": "on_mat"}],
             "lower": [{"op": "geometry", "zoom": 0.87}]}
    built = realisation_library(progs)
    written = write_realisations(tmp_path / "factors.toml", progs)
    loaded = load_realisations(tmp_path / "factors.toml")
    assert built.names == written.names == loaded.names == ["nominal", *progs]
    for name in progs:
        assert built[name] == loaded[name] == written[name], name
    assert built.scene == loaded.scene and built.objects == loaded.objects
