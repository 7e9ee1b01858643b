"""Probe (issue 23, F10): the temporary files a killed run leaves are removed by its rerun, and a
live writer's never are.

A child process runs ``roboart run`` and SIGKILLs itself at one chosen rename (each stage's file
is complete under its temporary name then: the worst moment); the rerun must leave no temporary
file in the run folder. A temporary file named by a live process stays.
"""
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "core"))  # the pipeline doubles
from pipeline_doubles import register_doubles, write_config  # noqa: E402

from roboart.cli import main  # noqa: E402
from roboart.core.runstore import RunStore  # noqa: E402
from sec_cli_helpers import sets  # noqa: E402,F401  (a fixture)

register_doubles()
TEMPORARY = re.compile(r"(^\.tmp-|\.tmp-\d+-\d+$|\.jpg\.\d+$)")  # atomic_write, the audit recording, thumbnails

KILLED_RUN = """import os, signal, sys
sys.path.insert(0, sys.argv[1])
from pipeline_doubles import register_doubles
register_doubles()
target, real = sys.argv[4], os.replace

def replace(src, dst, *args, **kwargs):
    name, dst = os.path.basename(str(src)), str(dst)
    hit = {"predictions": dst.endswith("predictions.json"), "report": dst.endswith("report.md"),
           "config": dst.endswith("config.json"), "blob": "/blobs/" in dst,
           "audit": name.startswith(".audit.rrd.tmp-"), "thumbnail": "/audit-cache/" in dst}[target]
    if hit:
        os.kill(os.getpid(), signal.SIGKILL)  # the file is complete under its temporary name
    return real(src, dst, *args, **kwargs)

os.replace = replace
from roboart.cli import main
sys.exit(main(["run", sys.argv[2], "--out", sys.argv[3], "-q"]))
"""


def temporary_files(run: Path) -> list[str]:
    return sorted(str(p.relative_to(run)) for p in run.rglob("*") if TEMPORARY.search(p.name))


SLOW = pytest.mark.slow  # each kill is a run and its rerun (~15 s on 2 busy cores): two stay in the default suite


@pytest.mark.parametrize("stage", ["predictions", "audit", pytest.param("config", marks=SLOW),
                                   pytest.param("blob", marks=SLOW), pytest.param("report", marks=SLOW),
                                   pytest.param("thumbnail", marks=SLOW)])
def test_the_rerun_removes_what_a_killed_run_left(tmp_path, sets, stage):  # noqa: F811
    cfg = write_config(tmp_path, sets, n_per_factor=3)
    out = tmp_path / "run"
    child = subprocess.run([sys.executable, "-c", KILLED_RUN, str(Path(__file__).resolve().parents[1] / "core"),
                            str(cfg), str(out), stage], capture_output=True, text=True, timeout=300,
                           env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert child.returncode == -9, child.stderr[-3000:]
    left = temporary_files(out)
    assert left, "the kill left no temporary file: the probe did not reach its stage"
    assert main(["run", str(cfg), "--out", str(out), "-q"]) == 0
    assert temporary_files(out) == [], f"left by the killed run ({left}) and kept by its rerun"
    assert (out / "predictions.json").is_file() and (out / "audit.rrd").is_file()


def test_a_live_writers_temporary_files_stay(tmp_path, sets):  # noqa: F811
    cfg = write_config(tmp_path, sets, n_per_factor=3)
    out = tmp_path / "run"
    assert main(["run", str(cfg), "--out", str(out), "-q"]) == 0
    live = subprocess.Popen([sys.executable, "-c", "import sys; sys.stdin.readline()"], stdin=subprocess.PIPE)
    try:
        mine = [out / f".tmp-{live.pid}-abcdefgh", out / f".audit.rrd.tmp-{live.pid}-140000",
                out / "blobs" / "ab" / f".tmp-{live.pid}-abcdefgh"]
        dead = [out / ".tmp-4194000-abcdefgh", out / ".audit.rrd.tmp-4194001-7"]
        old = out / ".tmp-abcdefgh"  # an older roboart's name, without the pid
        for p in mine + dead + [old]:
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(b"half a file")
        recent = time.time() - 60
        os.utime(old, (recent, recent))
        RunStore.open(out).close()
        assert all(p.exists() for p in mine) and old.exists()  # live writer; too recent to judge
        assert not any(p.exists() for p in dead)
        day_old = time.time() - 2 * 24 * 3600
        os.utime(old, (day_old, day_old))
        RunStore.open(out).close()
        assert not old.exists() and all(p.exists() for p in mine)
    finally:
        live.communicate(b"\n", timeout=30)
