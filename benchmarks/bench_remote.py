"""Remote calls per second against a fake API with 1 s latency, by calls in flight N.

Peer: one call at a time (N = 1, what `roboart run` did before ``[editor] concurrency``). A whole
`Run.run` (edit, critique, embed, score) with the Gemini editor (one candidate per image) and
the Gemini critic, both against a local ``http.server`` on 127.0.0.1 that answers each request
after ``--latency`` seconds (tests/core/http_fakes.py: ``FakeServer``, ``gemini_api``), on tiny
16x16 observation sets and the fake embedder of tests/core/pipeline_doubles.py, so that the
remote calls are the whole cost. Each N runs into a fresh run directory (no cache hits).

    python benchmarks/bench_remote.py [--cells 32] [--latency 1.0] [--n 1 2 4 8 16] [--rpm 120]

Measured on the 2-core development machine, shared with other jobs (Python 3.11.7; 32 cells = 32
edits then 32 critiques; 1 s latency), `python benchmarks/bench_remote.py`:

| N (concurrency) | wall s | requests | requests / s | speed-up vs N = 1 |
|---|---|---|---|---|
| 1 | 65.3 | 64 | 0.98 | 1.0 |
| 2 | 32.4 | 64 | 1.97 | 2.0 |
| 4 | 16.6 | 64 | 3.85 | 3.9 |
| 8 | 8.6 | 64 | 7.41 | 7.6 |
| 16 | 4.6 | 64 | 13.82 | 14.1 |
| 16, requests_per_minute = 120 | 33.5 | 64 | 1.91 | 2.0 |

Each pass (the edits, then the critiques) takes ceil(32 / N) rounds of 1 s, so throughput grows as
N up to 16; the rest (0.6 s at N = 16, 1.3 s at N = 1) is the pipeline's own work around the
requests. With a pace of 120 requests per minute N no longer matters: 2 requests per second.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "core"))
from http_fakes import FakeServer, gemini_api  # noqa: E402
from pipeline_doubles import LIBRARY, make_sets, register_doubles  # noqa: E402

from roboart.core.config import RunConfig  # noqa: E402
from roboart.core.run import Run  # noqa: E402
from roboart.core.runstore import RunStore  # noqa: E402

KEY = "AIza-bench-not-a-real-key-000"


def config(root: Path, sets: dict[str, Path], url: str, n: int, cells: int, rpm: float | None) -> Path:
    pace = f"requests_per_minute = {rpm}\n" if rpm else ""
    text = f"""
[observations]
nominal = "{sets['nominal']}"
val = "{sets['val']}"
[factors]
library = "{root / 'library.toml'}"
names = ["light_red"]
[editor]
name = "gemini"
concurrency = {n}
{pace}params = {{ base_url = "{url}", model = "img-bench", resolution = 16, timeout = 30 }}
[critic]
name = "gemini"
concurrency = {n}
{pace}params = {{ base_url = "{url}", model = "vlm-bench", timeout = 30 }}
[edit]
n_candidates = 1
n_per_factor = {cells // 2}
[[policies]]
name = "toy"
embedder = "fake-embedder"
[scoring]
k = 3
r_nom = 0.75
"""
    path = root / f"run-{n}-{rpm}-{cells}.toml"
    path.write_text(text)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cells", type=int, default=32, help="images edited and judged (two cameras each observation)")
    ap.add_argument("--latency", type=float, default=1.0, help="seconds the fake API takes per request")
    ap.add_argument("--n", type=int, nargs="+", default=[1, 2, 4, 8, 16], help="calls in flight to measure")
    ap.add_argument("--rpm", type=float, default=120, help="one more run at the largest N with this pace (0: none)")
    args = ap.parse_args()
    os.environ["GEMINI_API_KEY"] = KEY
    register_doubles()
    root = Path(tempfile.mkdtemp(prefix="bench-remote-"))
    (root / "library.toml").write_text(LIBRARY)
    sets = make_sets(root / "sets", n_val=max(1, args.cells // 2))
    runs = [(n, None) for n in args.n] + ([(max(args.n), args.rpm)] if args.rpm else [])
    with FakeServer([gemini_api]) as warm:  # imports and first-call costs stay out of the first row
        pipe = Run.open(RunConfig.load(config(root, sets, warm.url, 1, 2, None)), RunStore.open(root / "warm-up"),
                        quiet=True, audit=False)
        pipe.run()
        pipe.store.close()
    print("| N (concurrency) | wall s | requests | requests / s | speed-up vs N = 1 |\n|---|---|---|---|---|")
    base = None
    with FakeServer([gemini_api], delay=args.latency) as srv:
        for n, rpm in runs:
            before = len(srv.requests)
            pipe = Run.open(RunConfig.load(config(root, sets, srv.url, n, args.cells, rpm)),
                            RunStore.open(root / f"run-{n}-{rpm}"), quiet=True, audit=False)
            t = time.perf_counter()
            pipe.run()
            wall = time.perf_counter() - t
            pipe.store.close()
            reqs = len(srv.requests) - before
            rate = reqs / wall
            base = base or (rate if n == 1 else None)
            label = f"{n}" + (f", requests_per_minute = {rpm:g}" if rpm else "")
            speed = f"{rate / base:.1f}" if base else "-"
            print(f"| {label} | {wall:.1f} | {reqs} | {rate:.2f} | {speed} |", flush=True)


if __name__ == "__main__":
    main()
