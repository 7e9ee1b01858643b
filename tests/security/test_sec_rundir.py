"""Probe: run-directory hygiene. Orphan embedding files of a killed run are
removed; another configuration does not silently overwrite a run; two processes do not do one
run's work twice (the dashboard still reads and reviews meanwhile); an observation index cannot
make the run copy files from outside its set."""
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "core"))  # the pipeline doubles
from pipeline_doubles import make_sets, register_doubles, write_config  # noqa: E402

from roboart.cli import main  # noqa: E402
from sec_cli_helpers import one_line_error, sets  # noqa: E402,F401  (sets: a fixture)
from roboart.core.config import RunConfig  # noqa: E402
from roboart.core.run import Run  # noqa: E402
from roboart.core.runstore import RunStore  # noqa: E402

register_doubles()
ORPHAN = ".tmp-" + "ab" * 32 + "-4194000-1.npy"  # save_embeddings' temporary name, from a dead pid


@pytest.fixture()
def done_run(tmp_path, sets):
    """A finished tiny run: (config path, run dir)."""
    cfg = write_config(tmp_path, sets, n_per_factor=4)
    out = tmp_path / "run"
    assert main(["run", str(cfg), "--out", str(out), "-q"]) == 0
    return cfg, out


class LockHolder:
    """Another process holding RUN_DIR/run.lock as a run does (flock, its pid written in the file)."""

    CODE = ("import fcntl, os, sys\n"
            "fd = os.open(os.path.join(sys.argv[1], 'run.lock'), os.O_RDWR | os.O_CREAT, 0o644)\n"
            "fcntl.flock(fd, fcntl.LOCK_EX)\n"
            "os.ftruncate(fd, 0); os.write(fd, f'pid {os.getpid()}: probe holder'.encode())\n"
            "print('held', flush=True); sys.stdin.readline()\n")

    def __init__(self, run_dir: Path) -> None:
        self.proc = subprocess.Popen([sys.executable, "-c", self.CODE, str(run_dir)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True)
        assert self.proc.stdout.readline().strip() == "held"

    def close(self) -> None:
        self.proc.communicate("\n", timeout=60)


SLOW_RUN = """import os, sys, time
sys.path.insert(0, sys.argv[1])
from pipeline_doubles import FakeEditor, register_doubles
from roboart.core.editors.base import EDITORS

class GatedEditor(FakeEditor):
    # light_red as usual; then waits for LOG.go: the run stays in progress until the test lets it go on
    def edit(self, image, factor, *args, **kwargs):
        out = super().edit(image, factor, *args, **kwargs)
        while factor.name == "mat_blue" and not os.path.exists(self.log + ".go"):
            time.sleep(0.02)
        return out

register_doubles()
EDITORS.register("fake-editor", GatedEditor)
from roboart.cli import main
sys.exit(main(["run", sys.argv[2], "--out", sys.argv[3], "-q"]))
"""


def _predictions(out: Path) -> dict:
    return json.loads((out / "predictions.json").read_text())["policies"]["toy"]


def _edit_set(out: Path) -> list:
    store = RunStore.open(out)
    return [(oid, store.observation("edit", oid)["images"]) for oid in store.observation_ids("edit")]


# --- orphan temporary files -------------------------------------------------------------------
def test_orphan_tmp_embeddings_are_removed_when_the_store_opens(done_run):
    _, out = done_run
    orphan = out / "embeddings" / ORPHAN
    holder = LockHolder(out)
    try:
        orphan.write_bytes(b"half an array")  # as if the holder were writing it
        RunStore.open(out).close()
        assert orphan.exists()  # a run holds the lock: its temporary files are left alone
    finally:
        holder.close()  # ... then dies without removing it
    RunStore.open(out).close()
    assert not orphan.exists()
    assert list((out / "embeddings").glob("*.npy"))  # the finished embeddings stay


# --- another configuration into the same run directory --------------------------------------
@pytest.mark.parametrize("what, change", [
    ("the edit set", lambda t, sets: t.replace("[observations]\n", f'[observations]\nedit = "{sets["nominal"]}"\n')),
    ("editor", lambda t, sets: t.replace('name = "fake-editor"', 'name = "fake-editor"\nparams = { strength = 0.9 }')),
    ("edit.seed", lambda t, sets: t.replace("seed = 7", "seed = 8")),
])
def test_a_different_config_is_refused_not_overwritten(done_run, sets, capsys, what, change):
    cfg, out = done_run
    compatible = cfg.with_name("rescored.toml")  # scoring and n_per_factor may change: runs, keeps the edits
    compatible.write_text(cfg.read_text().replace("k = 3", "k = 2").replace("n_per_factor = 4", "n_per_factor = 2"))
    assert main(["run", str(compatible), "--out", str(out), "-q"]) == 0
    before = _predictions(out)
    assert before["k"] == 2 and all(f["n_kept"] > 0 for f in before["factors"].values())
    edit_rows = _edit_set(out)
    other = cfg.with_name("other.toml")
    other.write_text(change(cfg.read_text(), sets))
    assert other.read_text() != cfg.read_text()
    line = one_line_error(capsys, ["run", other, "--out", out, "-q"])
    assert what in line and "--out" in line and "--allow-config-change" in line
    assert _edit_set(out) == edit_rows and _predictions(out) == before
    assert RunStore.open(out).config == RunConfig.load(compatible).to_json()
    # the documented way through: the flag
    assert main(["run", str(other), "--out", str(out), "-q", "--allow-config-change"]) == 0


# --- one run at a time ------------------------------------------------------------------------
def test_a_second_process_is_refused_while_a_run_holds_the_directory(tmp_path, sets, capsys):
    cfg = write_config(tmp_path, sets, n_per_factor=3)
    log = tmp_path / "edits.log"
    cfg.write_text(cfg.read_text().replace('name = "fake-editor"', f'name = "fake-editor"\nparams = {{ log = "{log}" }}'))
    out = tmp_path / "run"
    first = subprocess.Popen([sys.executable, "-c", SLOW_RUN, str(Path(__file__).resolve().parents[1] / "core"),
                              str(cfg), str(out)], stderr=subprocess.PIPE, text=True,
                             env=dict(os.environ, OMP_NUM_THREADS="1"))
    try:
        deadline = time.time() + 60
        while not (log.is_file() and "mat_blue" in log.read_text()) and time.time() < deadline:
            time.sleep(0.05)  # light_red is done, mat_blue is being edited (until edits.log.go)
        line = one_line_error(capsys, ["run", cfg, "--out", out, "-q"])
        assert "in use" in line and f"pid {first.pid}" in line
        # meanwhile the dashboard opens and reviews the run; a run it starts is refused, not doubled
        from roboart.dashboard.model import DashboardModel

        store = RunStore.open(out)
        pipe = Run(RunConfig.load(cfg), store, quiet=True)
        model = DashboardModel(store, audit=False,
                               job_fn=lambda m, factor, on_progress: pipe.run_factor(factor, on_progress=on_progress))
        model.review.set_filters(factor="light_red")
        model.override("reject")  # reviewing needs no lock: the decision is stored at once
        assert len(store.overrides()) == 1
        model.run_factor(pipe.library["mat_blue"])
        assert model.jobs.wait(60)
        assert [j.state for j in model.jobs.jobs.values()] == ["failed", "failed"]  # the override's re-run too
        assert "in use" in model.jobs.jobs["mat_blue"].message
    finally:
        log.with_name(log.name + ".go").touch()
        assert first.wait(120) == 0, first.stderr.read()
    edits = log.read_text().splitlines()
    assert len(edits) == len(set(edits)) == 2 * 3 * 2  # factors x observations x cameras, each once
    model.run_factor(pipe.library["mat_blue"])  # once the run is done, the dashboard's job runs
    assert model.jobs.wait(60) and model.jobs.jobs["mat_blue"].state == "done"
    assert set(model.threshold.data.factors) == {"light_red", "mat_blue"}
    assert len(log.read_text().splitlines()) == 12  # every edit came from the store


# --- image paths stay inside the set ----------------------------------------------------------
@pytest.mark.parametrize("how", ["dotdot", "absolute", "symlink"])
def test_image_paths_outside_the_set_are_refused_before_reading(tmp_path, sets, capsys, how):
    secret = tmp_path / "secret.txt"
    secret.write_bytes(b"root:x:0:0:do-not-copy\n")
    val = tmp_path / "val_hostile"
    shutil.copytree(sets["val"], val)
    lines = (val / "observations.jsonl").read_text().splitlines()
    entry = json.loads(lines[1])
    if how == "symlink":
        target = val / entry["images"]["wrist"]
        target.unlink()
        target.symlink_to(secret)
    else:
        entry["images"]["wrist"] = os.path.relpath(secret, val) if how == "dotdot" else str(secret)
        lines[1] = json.dumps(entry)
        (val / "observations.jsonl").write_text("\n".join(lines) + "\n")
    cfg = write_config(tmp_path, {"nominal": sets["nominal"], "val": val})
    out = tmp_path / "run"
    line = one_line_error(capsys, ["run", cfg, "--out", out, "-q"])
    copied = [p for p in out.rglob("*") if p.is_file() and p.read_bytes() == secret.read_bytes()]
    assert copied == []
    assert "outside the set's folder" in line
    if how != "symlink":
        assert not out.exists()  # refused when the index is read, before the run directory exists
