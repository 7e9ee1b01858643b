"""Shared by the LeRobot probes: hostile copies of the LeRobot-written fixture, edited in place,
and what the tree around them holds (to prove an import wrote nothing outside its --out)."""
import io
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "lerobot_v3_kuka_pick_sim"
EPISODES = Path("meta/episodes/chunk-000/file-000.parquet")
DATA = Path("data/chunk-000/file-000.parquet")
VIDEO = Path("videos/observation.images.overhead/chunk-000/file-000.mp4")
OVERHEAD = "observation.images.overhead"


def copy_fixture(dst: Path) -> Path:
    shutil.copytree(FIXTURE, dst)
    return dst


def edit_info(root: Path, **changes) -> None:
    path = root / "meta" / "info.json"
    info = json.loads(path.read_text())
    info.update(changes)
    path.write_text(json.dumps(info))


def set_column(root: Path, rel: Path, column: str, values, type_=None) -> None:
    """Replace (or add) one column of a parquet file of the dataset."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = root / rel
    t = pq.read_table(path)
    arr = pa.array(values, type_)
    if column in t.column_names:
        t = t.set_column(t.schema.get_field_index(column), column, arr)
    else:
        t = t.append_column(column, arr)
    pq.write_table(t, path)


def png_bytes(h: int = 8, w: int = 8) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.full((h, w, 3), 77, np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def add_image_feature(root: Path, key: str, cells) -> None:
    """An image feature ``key`` (dtype image) whose frame-table column holds ``cells`` ({bytes, path})."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    n = pq.read_metadata(root / DATA).num_rows
    cells = cells if isinstance(cells, list) else [cells] * n
    set_column(root, DATA, key, cells, pa.struct([("bytes", pa.binary()), ("path", pa.string())]))
    info = json.loads((root / "meta" / "info.json").read_text())
    info["features"][key] = {"dtype": "image", "shape": [8, 8, 3], "names": ["height", "width", "channels"]}
    (root / "meta" / "info.json").write_text(json.dumps(info))


def tree(folder: Path) -> dict[str, int]:
    """Every path under ``folder`` (files and folders) -> its size (folders 0), symlinks not followed."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(folder):
        for n in dirnames + filenames:
            p = Path(dirpath) / n
            out[str(p.relative_to(folder))] = 0 if p.is_dir() and not p.is_symlink() else p.lstat().st_size
    return out


def run_cli_bounded(argv, timeout_s: float = 60, memory_gb: float = 4):
    """The CLI in a child process under a memory limit (RLIMIT_AS) and a time limit, so a probe of
    an unbounded input cannot take the machine down: (return code or 'timeout', stderr, seconds)."""
    import time

    code = ("import resource, sys\n"
            f"resource.setrlimit(resource.RLIMIT_AS, ({int(memory_gb * 2**30)}, {int(memory_gb * 2**30)}))\n"
            "from roboart.cli import main\n"
            "sys.exit(main(sys.argv[1:]))\n")
    t0 = time.monotonic()
    try:
        p = subprocess.run([sys.executable, "-c", code, *map(str, argv)], capture_output=True, text=True,
                           timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return "timeout", "", time.monotonic() - t0
    return p.returncode, p.stderr, time.monotonic() - t0
