"""Probe: a LeRobot dataset is untrusted input (issue 23, F2 F4 F5 F6 F7).

F2  camera names from a dataset's feature keys never lead a write outside --out (nor outside the
    dataset cache, for a run config's ``{ lerobot = ... }`` source); refused before anything is written.
F4  --out replaces only an earlier import (its marker file): never the dataset, an unrelated
    folder, a folder holding the dataset, nor an existing OUT.tmp.
F5  every file a dataset names is confined to its folder: no ``..``, no absolute path, no symlink
    leading outside; a symlink inside the folder to a file inside it is followed.
F6  unbounded inputs are refused at once: huge episode ranges, format-spec widths, episode lengths,
    a FIFO where a file should be (each in a child process under a memory and a time limit).
F7  35 hostile datasets: each is one ``roboart: error:`` line, exit status 2, never a traceback.
"""
import json
import os
import sys
from pathlib import Path

import pytest

pytest.importorskip("pyarrow")
pytest.importorskip("av")

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sec_cli_helpers import one_line_error  # noqa: E402
from sec_lerobot_helpers import (DATA, EPISODES, FIXTURE, OVERHEAD, VIDEO, add_image_feature,  # noqa: E402
                                 copy_fixture, edit_info, png_bytes, run_cli_bounded, set_column, tree)

from roboart.cli import main  # noqa: E402
from roboart.core.observations import ObservationSet  # noqa: E402


@pytest.fixture
def ds(tmp_path):
    return copy_fixture(tmp_path / "ds")


def _import(*argv):
    return ["observations", "import-lerobot", *map(str, argv), "-q"]


# --- F2: camera names never lead a write outside --------------------------------------------------
@pytest.mark.parametrize("key", ["observation.images.../../../ESCAPED", "observation.images.a/../../../ESCAPED",
                                 "observation.images./tmp/ESCAPED", "observation.images.x\n"])
def test_f2_a_hostile_feature_key_writes_nothing_anywhere(tmp_path, ds, capsys, key):
    add_image_feature(ds, key, {"bytes": png_bytes(), "path": None})
    before = tree(tmp_path)
    line = one_line_error(capsys, _import(ds, "--out", tmp_path / "work" / "obs", "--episodes", "0"))
    assert "feature key" in line or "camera name" in line, line
    assert tree(tmp_path) == before  # no PNG outside, no OUT.tmp, no empty folder: nothing at all
    assert not Path("/tmp/ESCAPED.png").exists()


def test_f2_a_hostile_camera_name_chosen_by_renaming_is_refused(tmp_path, capsys):
    before = tree(tmp_path)
    one_line_error(capsys, _import(FIXTURE, "--out", tmp_path / "obs", "--cameras", f"{OVERHEAD}=../../x"))
    assert tree(tmp_path) == before


def test_f2_a_run_configs_dataset_source_imports_nothing_outside_the_cache(tmp_path, ds, monkeypatch):
    from roboart.core.datasets.lerobot import LeRobotOptions
    from roboart.core.datasets.sources import LeRobotSource, open_observations
    from roboart.core.errors import RoboartError

    add_image_feature(ds, "observation.images.../../../../ESCAPED", {"bytes": png_bytes(), "path": None})
    cache = tmp_path / "deep" / "cache"
    monkeypatch.setenv("ROBOART_DATASET_CACHE", str(cache))
    before = tree(tmp_path)
    with pytest.raises(RoboartError, match="feature key"):
        open_observations(LeRobotSource(ds, LeRobotOptions.parse(episodes="0")))
    assert {k: v for k, v in tree(tmp_path).items() if not k.startswith("deep")} == before
    assert not any(p.suffix == ".png" for p in tmp_path.rglob("*") if "deep" not in p.parts)


# --- F4: --out replaces only an earlier import ---------------------------------------------------
def test_f4_out_is_the_dataset(ds, capsys):
    before = tree(ds)
    assert "is the dataset" in one_line_error(capsys, _import(ds, "--out", ds, "--episodes", "0"))
    assert tree(ds) == before


def test_f4_out_inside_or_holding_the_dataset(tmp_path, ds, capsys):
    before = tree(tmp_path)
    assert "inside the dataset" in one_line_error(capsys, _import(ds, "--out", ds / "meta", "--episodes", "0"))
    assert "holds the dataset" in one_line_error(capsys, _import(ds, "--out", tmp_path, "--episodes", "0"))
    assert tree(tmp_path) == before


def test_f4_an_unrelated_folder_is_never_deleted(tmp_path, capsys):
    thesis = tmp_path / "work" / "thesis.txt"
    thesis.parent.mkdir()
    thesis.write_text("four years")
    line = one_line_error(capsys, _import(FIXTURE, "--out", thesis.parent, "--episodes", "0"))
    assert "not an earlier import" in line
    assert thesis.read_text() == "four years"
    one_line_error(capsys, _import(FIXTURE, "--out", thesis, "--episodes", "0"))  # a file
    assert thesis.read_text() == "four years"


def test_f4_an_existing_out_tmp_is_left_alone_and_an_earlier_import_replaced(tmp_path, capsys):
    out = tmp_path / "obs"
    keep = tmp_path / "obs.tmp" / "notes.txt"
    keep.parent.mkdir()
    keep.write_text("mine")
    assert main(_import(FIXTURE, "--out", out, "--episodes", "0")) == 0
    assert keep.read_text() == "mine" and len(ObservationSet(out)) == 1
    assert main(_import(FIXTURE, "--out", out, "--episodes", "0:3")) == 0  # an earlier import: replaced
    assert len(ObservationSet(out)) == 3 and keep.read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["obs", "obs.tmp"]  # no temporary folder left


def test_f4_a_symlinked_out_is_refused(tmp_path, capsys):
    real = tmp_path / "real"
    assert main(_import(FIXTURE, "--out", real, "--episodes", "0")) == 0
    (tmp_path / "link").symlink_to(real)
    assert "symlink" in one_line_error(capsys, _import(FIXTURE, "--out", tmp_path / "link", "--episodes", "0"))
    assert len(ObservationSet(real)) == 1


def test_f4_a_failed_import_leaves_the_earlier_one_and_no_temporary_folder(tmp_path, capsys):
    out = tmp_path / "obs"
    assert main(_import(FIXTURE, "--out", out, "--episodes", "0")) == 0
    ds = copy_fixture(tmp_path / "ds")
    (ds / VIDEO).write_bytes(b"\0" * 1000)
    one_line_error(capsys, _import(ds, "--out", out, "--episodes", "0"))
    assert len(ObservationSet(out)) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds", "obs"]


# --- F5: every file a dataset names stays inside it ---------------------------------------------
def _secret(tmp_path) -> Path:
    secret = tmp_path / "private.png"
    secret.write_bytes(png_bytes())
    return secret


@pytest.mark.parametrize("how", ["dotdot", "absolute"])
def test_f5_an_image_path_outside_the_dataset(tmp_path, ds, capsys, how):
    secret = _secret(tmp_path)
    rel = "../private.png" if how == "dotdot" else str(secret)
    add_image_feature(ds, "observation.images.cam", {"bytes": None, "path": rel})
    line = one_line_error(capsys, _import(ds, "--out", tmp_path / "obs", "--episodes", "0",
                                          "--cameras", "observation.images.cam"))
    assert "outside the dataset folder" in line
    assert not (tmp_path / "obs").exists()


@pytest.mark.parametrize("field, value", [
    ("data_path", "../outside/file-{file_index:03d}.parquet"), ("data_path", "/etc/passwd"),
    ("video_path", "/etc/{video_key}"), ("video_path", "videos/../../{video_key}.mp4")])
def test_f5_a_path_template_outside_the_dataset(tmp_path, ds, capsys, field, value):
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "file-000.parquet").write_bytes((ds / DATA).read_bytes())
    edit_info(ds, **{field: value})
    assert "outside the dataset folder" in one_line_error(capsys, _import(ds, "--out", tmp_path / "obs",
                                                                          "--episodes", "0"))


@pytest.mark.parametrize("which", [DATA, VIDEO, Path("meta/tasks.parquet"), EPISODES, Path("meta/info.json")])
def test_f5_a_symlink_leading_outside_is_refused(tmp_path, ds, capsys, which):
    target = tmp_path / "elsewhere" / which.name
    target.parent.mkdir()
    os.replace(ds / which, target)
    (ds / which).symlink_to(target)
    assert "outside the dataset folder" in one_line_error(capsys, _import(ds, "--out", tmp_path / "obs",
                                                                          "--episodes", "0"))


def test_f5_a_symlink_inside_the_dataset_is_followed(tmp_path, ds):
    """The decision: a symlink whose target lies inside the dataset folder is read (a dataset may
    share files between its parts); only where it leads decides."""
    moved = ds / "shared" / "file-000.parquet"
    moved.parent.mkdir()
    os.replace(ds / DATA, moved)
    (ds / DATA).symlink_to(Path("../../shared/file-000.parquet"))
    assert main(_import(ds, "--out", tmp_path / "obs", "--episodes", "0:2")) == 0
    assert len(ObservationSet(tmp_path / "obs")) == 2


# --- F6: unbounded inputs are refused at once -------------------------------------------------
def _bounded_error(argv, seconds=45.0):
    rc, err, took = run_cli_bounded(argv, timeout_s=seconds, memory_gb=2.5)
    assert rc == 2 and err.count("\n") == 1 and err.startswith("roboart: error: "), (rc, err[-2000:], took)
    return err


def test_f6_a_huge_split_range(tmp_path, ds):
    edit_info(ds, splits={"train": "0:100000000000"})
    err = _bounded_error(_import(ds, "--out", tmp_path / "obs", "--episodes", "train"))
    assert "no episode 12" in err or "past the largest index" in err


def test_f6_a_huge_format_width(tmp_path, ds):
    edit_info(ds, data_path="data/chunk-{chunk_index:>999999999}/file-{file_index:03d}.parquet")
    assert "at most 20 wide" in _bounded_error(_import(ds, "--out", tmp_path / "obs"))


def test_f6_a_huge_episode_length_with_every_timestep(tmp_path, ds):
    set_column(ds, EPISODES, "length", [10**12] + [5] * 11)
    err = _bounded_error(_import(ds, "--out", tmp_path / "obs", "--episodes", "0", "--timesteps", "all"))
    assert "must be an integer in 0..1000000000" in err


def test_f6_a_fifo_as_a_dataset_file(tmp_path, ds):
    (ds / VIDEO).unlink()
    os.mkfifo(ds / VIDEO)
    assert "not a regular file" in _bounded_error(_import(ds, "--out", tmp_path / "obs", "--episodes", "0"))
    (ds / DATA).unlink()
    os.mkfifo(ds / DATA)
    assert "not a regular file" in _bounded_error(_import(ds, "--out", tmp_path / "obs", "--episodes", "0"))


# --- F7: hostile datasets are one line each ---------------------------------------------------
def _deep(n):
    return "[" * n + "]" * n


def _nested_info(root):
    info = (root / "meta" / "info.json").read_text()
    (root / "meta" / "info.json").write_text(info[:-1] + ', "x": ' + _deep(200000) + "}")


def _column(rel, column, values, type_=None):
    def edit(root):
        import pyarrow as pa

        set_column(root, rel, column, values, None if type_ is None else getattr(pa, type_)())
    return edit


def _info(**changes):
    return lambda root: edit_info(root, **changes)


def _undecodable_video(root):
    """An MP4 whose metadata is not UTF-8 (PyAV decodes it when opening)."""
    import av

    path = root / VIDEO
    with av.open(str(path), "w") as c:
        c.metadata["title"] = "Q" * 32
        s = c.add_stream("mpeg4", rate=10)
        s.width = s.height = 16
        import numpy as np

        for _ in range(3):
            for p in s.encode(av.VideoFrame.from_ndarray(np.zeros((16, 16, 3), np.uint8), format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    path.write_bytes(path.read_bytes().replace(b"Q" * 32, b"\xff\xfe\xfd" * 10 + b"\xc3("))


def _string_state(root):
    import pyarrow as pa

    n = 175
    set_column(root, DATA, "observation.state", [["a", "b"]] * n, pa.list_(pa.string()))


def _image_cells(cells):
    return lambda root: add_image_feature(root, "observation.images.cam", cells)


HOSTILE = {
    "format field unknown": _info(data_path="data/{chunk}/file-{file_index:03d}.parquet"),
    "format field positional": _info(data_path="data/{0}/file.parquet"),
    "format field empty": _info(data_path="data/{}/file.parquet"),
    "format attribute": _info(data_path="data/{chunk_index.__class__}/f.parquet"),
    "format index": _info(video_path="videos/{video_key[0]}/f.mp4"),
    "format conversion": _info(data_path="data/{chunk_index!r}/f.parquet"),
    "format unbalanced": _info(data_path="data/{chunk_index/f.parquet"),
    "format spec on a str": _info(video_path="videos/{video_key:d}/f.mp4"),
    "format spec not int": _info(data_path="data/{chunk_index:s}/f.parquet"),
    "info nested deeply": _nested_info,
    "info not utf-8": lambda root: (root / "meta" / "info.json").write_bytes(b"\xff\xfe{}"),
    "fps infinite": lambda root: (root / "meta" / "info.json").write_text(
        (root / "meta" / "info.json").read_text().replace('"fps": 10', '"fps": 1e999')),
    "fps huge int": _info(fps=10**400),
    "splits a list": _info(splits=["train"]),
    "split not ranges": _info(splits={"train": "zero:twelve"}),
    "split huge digits": _info(splits={"train": "1" * 5000}),
    "video_path a number": _info(video_path=7),
    "length NaN": _column(EPISODES, "length", [float("nan")] * 12, "float64"),
    "length None": _column(EPISODES, "length", [None] * 12, "int64"),
    "length a string": _column(EPISODES, "length", ["many"] * 12, "string"),
    "length negative": _column(EPISODES, "length", [-5] * 12, "int64"),
    "chunk index NaN": _column(EPISODES, "data/chunk_index", [float("nan")] * 12, "float64"),
    "episode index None": _column(EPISODES, "episode_index", [None] * 12, "int64"),
    "from_timestamp NaN": _column(EPISODES, f"videos/{OVERHEAD}/from_timestamp", [float("nan")] * 12, "float64"),
    "from_timestamp a string": _column(EPISODES, f"videos/{OVERHEAD}/from_timestamp", ["soon"] * 12, "string"),
    "frame_index floats": _column(DATA, "frame_index", [float("nan")] * 175, "float64"),
    "timestamp NaN": _column(DATA, "timestamp", [float("nan")] * 175, "float32"),
    "timestamp strings": _column(DATA, "timestamp", ["t"] * 175, "string"),
    "task_index NaN": _column(DATA, "task_index", [float("nan")] * 175, "float64"),
    "tasks task_index None": _column(Path("meta/tasks.parquet"), "task_index", [None] * 6, "int64"),
    "state strings": _string_state,
    "video metadata not utf-8": _undecodable_video,
    "image cell a string": lambda root: (add_image_feature(root, "observation.images.cam", {"bytes": png_bytes()}),
                                         set_column(root, DATA, "observation.images.cam", ["x"] * 175)),
    "image path a directory": _image_cells({"bytes": None, "path": "meta"}),
    "image path with a NUL": _image_cells({"bytes": None, "path": "meta/\0x.png"}),
}


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_f7_a_hostile_dataset_is_one_line(tmp_path, ds, capsys, case):
    HOSTILE[case](ds)
    extra = ["--episodes", "train"] if case.startswith("split") else ["--episodes", "0"]
    if "image" in case:
        extra += ["--cameras", "observation.images.cam"]
    one_line_error(capsys, _import(ds, "--out", tmp_path / "obs", *extra))
    assert not (tmp_path / "obs").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]  # nothing written beside it either


def test_f7_the_probe_holds_35_cases():
    assert len(HOSTILE) == 35
