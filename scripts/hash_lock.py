"""Add sha256 hashes to a lock of exact pins (``name==version`` lines), as ``pip-compile --generate-hashes`` writes them.

    python scripts/hash_lock.py requirements/lock.txt [--download-dir DIR]

Each pin is fetched with ``pip download --no-deps`` from the indexes pip is configured with, so the
hash is that of the very file ``pip install`` picks on this platform (CPython 3.11, Linux x86_64 for
the tested set); ``pip hash`` computes it. Comment lines are kept; a pin that already has hashes gets
them replaced. ``scripts/install.sh dev`` installs such a lock with ``pip install --require-hashes``.
"""
from __future__ import annotations

import argparse
import hashlib
import re
import subprocess
import sys
import tempfile
from pathlib import Path

PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s\\;#]+)")


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def pins(text: str) -> list[tuple[str, str]]:
    return [(m.group(1), m.group(2)) for line in text.splitlines() if (m := PIN.match(line.strip()))]


def download(pinned: list[tuple[str, str]], where: Path) -> dict[str, Path]:
    req = where / "pins.txt"
    req.write_text("".join(f"{n}=={v}\n" for n, v in pinned))
    subprocess.run([sys.executable, "-m", "pip", "download", "-q", "--no-deps", "-d", str(where), "-r", str(req)],
                   check=True)
    found: dict[str, Path] = {}
    for f in where.iterdir():
        if f.suffix in (".whl", ".gz", ".zip") :
            stem = f.name[:-len(".tar.gz")] if f.name.endswith(".tar.gz") else f.stem
            name = stem.split("-")[0]
            found[_norm(name)] = f
    missing = [n for n, _ in pinned if _norm(n) not in found]
    if missing:
        raise SystemExit(f"hash_lock: no file downloaded for {', '.join(missing)}")
    return found


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def hashed(text: str, files: dict[str, Path]) -> str:
    out = []
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("--hash="):
            continue  # replaced below
        m = PIN.match(s)
        if not m:
            out.append(line)
            continue
        out.append(f"{m.group(1)}=={m.group(2)} \\")
        out.append(f"    --hash=sha256:{sha256(files[_norm(m.group(1))])}")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("lock", type=Path)
    ap.add_argument("--download-dir", type=Path, default=None, help="reuse (or keep) the downloaded files here")
    args = ap.parse_args(argv)
    text = args.lock.read_text()
    with tempfile.TemporaryDirectory() as tmp:
        where = args.download_dir or Path(tmp)
        where.mkdir(parents=True, exist_ok=True)
        files = download(pins(text), where)
        args.lock.write_text(hashed(text, files))
    print(f"hash_lock: {len(files)} pins of {args.lock} hashed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
