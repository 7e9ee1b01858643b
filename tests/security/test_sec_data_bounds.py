"""Probe (issue 23, F6): data files are read within bounds. A gzip bomb as the dashboard's
snapshot costs at most its cap in memory, not its expanded size; a FIFO in place of an
observation's image file is one error line, never a run that hangs. Each runs in a child process
under a memory and a time limit, so a regression fails the probe instead of the machine."""
import gzip
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "core"))  # the pipeline doubles
from pipeline_doubles import write_config  # noqa: E402

from sec_cli_helpers import sets  # noqa: E402,F401  (a fixture)

READ_SNAPSHOT = """import resource, sys
from pathlib import Path
limit = int(1.5 * 2**30)
resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
from roboart.dashboard import snapshot

class EmptyStore:
    def policies(self): return []
    def factors(self): return []

print(snapshot.seed(EmptyStore(), None, Path(sys.argv[1])))
hwm = [line for line in open("/proc/self/status") if line.startswith("VmHWM:")][0]
print(int(hwm.split()[1]) // 1024)  # this process's peak resident MiB (ru_maxrss would count the parent's)
"""


def test_a_gzip_bomb_snapshot_is_not_expanded(tmp_path):
    member = gzip.compress(b" " * 2**24, mtime=0)  # 16 MiB of JSON whitespace in 16 kB
    bomb = tmp_path / "snapshot.json.gz"
    bomb.write_bytes(member * 128)  # 2 GiB expanded, 2 MB on disk
    assert bomb.stat().st_size < 3 * 2**20
    p = subprocess.run([sys.executable, "-c", READ_SNAPSHOT, str(bomb)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    seeded, peak_mib = p.stdout.split()
    assert seeded == "None" and int(peak_mib) < 400, (seeded, peak_mib)


def test_a_snapshot_within_the_cap_is_still_read(tmp_path):
    from roboart.dashboard.snapshot import read_snapshot

    good = tmp_path / "snapshot.json.gz"
    good.write_bytes(gzip.compress(json.dumps({"format": "x", "pad": " " * 2**20}).encode()))
    assert read_snapshot(good)["format"] == "x"
    for bad in (b"not gzip", gzip.compress(b"[1, 2]"), gzip.compress(b"[" * 100000 + b"]" * 100000)):
        good.write_bytes(bad)
        assert read_snapshot(good) is None


def test_a_fifo_as_an_image_file_does_not_hang_a_run(tmp_path, sets):  # noqa: F811
    val = tmp_path / "val_fifo"
    shutil.copytree(sets["val"], val)
    first = json.loads((val / "observations.jsonl").read_text().splitlines()[0])
    image = val / first["images"]["wrist"]
    image.unlink()
    os.mkfifo(image)
    cfg = write_config(tmp_path, {"nominal": sets["nominal"], "val": val})
    code = ("import sys; sys.path.insert(0, sys.argv[1])\n"
            "from pipeline_doubles import register_doubles; register_doubles()\n"
            "from roboart.cli import main; sys.exit(main(['run', sys.argv[2], '--out', sys.argv[3], '-q']))\n")
    try:
        p = subprocess.run([sys.executable, "-c", code, str(Path(__file__).resolve().parents[1] / "core"), str(cfg),
                            str(tmp_path / "run")], capture_output=True, text=True, timeout=90)
    except subprocess.TimeoutExpired:
        raise AssertionError("roboart run hung on a FIFO in place of an image file") from None
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and lines[0].startswith("roboart: error: "), p.stderr[-2000:]
    assert str(image) in lines[0] and "not a regular file" in lines[0]
