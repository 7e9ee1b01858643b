"""kNN cosine scoring: roboart's KNNScorer vs FAISS IndexFlatIP vs scikit-learn brute force.

    python benchmarks/bench_scoring.py            # the two cases below (needs ~6 GB RAM, minutes)
    python benchmarks/bench_scoring.py --quick    # a small smoke run

Cases: A = |S_nom| 3000, 1300 queries, D 512, k 5 (the hybrid policy's shape);
B = |S_nom| 500, 1300 queries, D 264,195, k 10 (the diffusion policy's 515 x 513 tokens).

Each method runs in a fresh subprocess that loads the same float32 .npy files fully into memory,
so that peak memory (the kernel's RSS high-water mark, VmHWM) is its own. Reported per method:
- time: best (and median) of --repeat rounds, methods run round robin so that each sees the
  same spread of machine load; one run is the whole job (fit + search of all queries; FAISS includes the
  L2-normalised copies it needs, since its inner product is only a cosine on unit vectors and the
  caller's arrays must survive; scikit-learn is NearestNeighbors(metric="cosine",
  algorithm="brute").fit().kneighbors()),
- GFLOP/s = 2 * queries * |S_nom| * D / time (the matrix product that dominates),
- peak = VmHWM minus the RSS before loading (after imports and a warm-up call on toy 64 x 32
  data, so library start-up is not counted), relative to the embeddings' own size (nominal +
  queries bytes): 1.0x means nothing beyond the data itself,
- max |distance - ours| as an agreement check.
On a machine shared with other busy processes, run it with OMP_WAIT_POLICY=PASSIVE (inherited by
every worker): OpenMP threads that spin at barriers while their peers are descheduled make
torch's many short parallel regions very slow (case A: 0.55 s instead of 0.06 s here at a load
average of 3.5 on 2 CPUs); FAISS, with fewer and longer regions, is hardly affected.
The machine's fp32 matrix-product rate is torch.mm on case B's data, (1300 x D) @ (D x 500),
in the same round robin. Ratios are against FAISS.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CASES = {
    "A": dict(n_nom=3000, n_q=1300, dim=512, k=5),
    "B": dict(n_nom=500, n_q=1300, dim=264_195, k=10),
}
QUICK = {
    "A": dict(n_nom=3000, n_q=1300, dim=512, k=5),
    "B": dict(n_nom=500, n_q=1300, dim=26_420, k=10),
}
METHODS = ("roboart", "faiss", "sklearn")


def _status_kib(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise RuntimeError(field)


# ------------------------------------------------------------------------------------------
# worker (one method, one case, in its own process)
# ------------------------------------------------------------------------------------------


def job(method: str, nominal: np.ndarray, queries: np.ndarray, k: int):
    """One complete kNN cosine search; returns (dist (n, k) float64, idx)."""
    if method == "roboart":
        from roboart.core.scoring import KNNScorer

        return KNNScorer(k=k, metric="cosine").fit(nominal).kneighbors(queries)
    if method == "faiss":
        import faiss

        nom = nominal.copy()           # normalise_L2 works in place; the caller keeps its data
        faiss.normalize_L2(nom)
        index = faiss.IndexFlatIP(nom.shape[1])
        index.add(nom)
        del nom
        q = queries.copy()
        faiss.normalize_L2(q)
        sim, idx = index.search(q, k)
        return 1.0 - sim.astype(np.float64), idx
    from sklearn.neighbors import NearestNeighbors

    nn = NearestNeighbors(n_neighbors=k, metric="cosine", algorithm="brute").fit(nominal)
    return nn.kneighbors(queries)


def worker(method: str, folder: Path, k: int, repeat: int) -> dict:
    import torch

    if method == "matmul":  # the bare product of case B's shapes, on the same data
        a = torch.from_numpy(np.load(folder / "queries.npy"))
        b = torch.from_numpy(np.load(folder / "nominal.npy"))
        torch.mm(a[:64], b[:64].T)     # warm-up
        times = []
        for _ in range(repeat):
            t = time.perf_counter()
            torch.mm(a, b.T)
            times.append(time.perf_counter() - t)
        return {"time": min(times), "times": times}

    # warm-up on toy data, so that library start-up (thread pools, BLAS init) is not charged as
    # memory proportional to the embeddings; then the baseline
    rng = np.random.default_rng(1)
    job(method, rng.standard_normal((64, 32), dtype=np.float32),
        rng.standard_normal((16, 32), dtype=np.float32), min(k, 8))
    base_kib = _status_kib("VmRSS")
    nominal = np.load(folder / "nominal.npy")
    queries = np.load(folder / "queries.npy")
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        dist, idx = job(method, nominal, queries, k)
        times.append(time.perf_counter() - t)
    np.save(folder / f"dist_{method}.npy", np.asarray(dist, dtype=np.float64))
    return {"time": min(times), "times": times,
            "peak_extra_bytes": (_status_kib("VmHWM") - base_kib) * 1024}


def run_worker(method: str, folder: Path, k: int, repeat: int, threads: int | None) -> dict:
    cmd = [sys.executable, __file__, "--worker", method, "--folder", str(folder), "--k", str(k),
           "--repeat", str(repeat)]
    env = dict(os.environ)
    if threads:  # every BLAS / OpenMP runtime of every method gets the same count
        for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
            env[var] = str(threads)
    out = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if out.returncode != 0:
        raise SystemExit(f"{method} worker failed:\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


# ------------------------------------------------------------------------------------------
# driver
# ------------------------------------------------------------------------------------------


def make_case(folder: Path, n_nom: int, n_q: int, dim: int, k: int, seed: int = 0) -> int:
    """Embedding-like data: a shared component plus per-row noise (cosine sims away from 0)."""
    rng = np.random.default_rng(seed)
    common = rng.standard_normal(dim, dtype=np.float32)
    for name, rows in (("nominal", n_nom), ("queries", n_q)):
        arr = rng.standard_normal((rows, dim), dtype=np.float32)
        arr += common
        np.save(folder / f"{name}.npy", arr)
        del arr
    (folder / "meta.json").write_text(json.dumps(dict(n_nom=n_nom, n_q=n_q, dim=dim, k=k)))
    return 4 * (n_nom + n_q) * dim


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small smoke run (case B at D = 26,420)")
    ap.add_argument("--repeat", type=int, default=None, help="runs per method (best is reported)")
    ap.add_argument("--cases", default="A,B")
    ap.add_argument("--threads", type=int, default=None,
                    help="threads for every method (OMP/MKL/OPENBLAS_NUM_THREADS); default: libraries' own")
    ap.add_argument("--worker", choices=METHODS + ("matmul",), help=argparse.SUPPRESS)
    ap.add_argument("--folder", help=argparse.SUPPRESS)
    ap.add_argument("--k", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()

    if args.worker:
        print(json.dumps(worker(args.worker, Path(args.folder), args.k, args.repeat)))
        return

    cases = QUICK if args.quick else CASES
    repeat = args.repeat or (1 if args.quick else 3)
    import torch

    threads = args.threads or f"default ({torch.get_num_threads()})"
    print(f"# bench_scoring: torch {torch.__version__}, {os.cpu_count()} CPUs, threads {threads}, "
          f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', '(unset)')}, "
          f"repeat {repeat}{' (quick)' if args.quick else ''}")
    results = {}
    with tempfile.TemporaryDirectory(prefix="bench_scoring_") as tmp:
        for name in args.cases.split(","):
            c = cases[name]
            folder = Path(tmp) / name
            folder.mkdir()
            emb_bytes = make_case(folder, **c)
            flops = 2.0 * c["n_q"] * c["n_nom"] * c["dim"]
            load_before = os.getloadavg()[0]
            methods = METHODS + (("matmul",) if name == "B" else ())
            rows = {m: {"times": []} for m in methods}
            for _ in range(repeat):  # round robin: each method sees the same spread of machine load
                for method in methods:
                    res = run_worker(method, folder, c["k"], 1, args.threads)
                    rows[method]["times"] += res["times"]
                    rows[method]["time"] = min(rows[method]["times"])
                    if "peak_extra_bytes" in res:
                        rows[method]["peak_extra_bytes"] = max(res["peak_extra_bytes"],
                                                               rows[method].get("peak_extra_bytes", 0))
            ours = np.load(folder / "dist_roboart.npy")
            for method in METHODS:
                rows[method]["max_abs_diff"] = float(np.abs(np.load(folder / f"dist_{method}.npy") - ours).max())
            results[name] = dict(case=c, emb_bytes=emb_bytes, flops=flops, rows=rows,
                                 load=(load_before, os.getloadavg()[0]))
            for f in folder.glob("*.npy"):
                f.unlink()

    for name, r in results.items():
        c, rows = r["case"], r["rows"]
        print(f"\nCase {name}: |S_nom| {c['n_nom']}, {c['n_q']} queries, D {c['dim']:,}, k {c['k']}; "
              f"embeddings {r['emb_bytes'] / 2**20:,.1f} MiB; 1-min load average {r['load'][0]:.1f} -> "
              f"{r['load'][1]:.1f} on {os.cpu_count()} CPUs")
        print(f"{'method':<24} {'best s':>8} {'median s':>9} {'vs FAISS':>9} {'GFLOP/s':>8} {'peak/emb':>9} "
              f"{'max|d-ours|':>12}")
        faiss_t = rows["faiss"]["time"]
        for method in METHODS:
            row = rows[method]
            label = {"roboart": "roboart KNNScorer", "faiss": "FAISS IndexFlatIP",
                     "sklearn": "sklearn brute cosine"}[method]
            print(f"{label:<24} {row['time']:>8.3f} {np.median(row['times']):>9.3f} {faiss_t / row['time']:>8.2f}x "
                  f"{r['flops'] / row['time'] / 1e9:>8.1f} {row['peak_extra_bytes'] / r['emb_bytes']:>8.2f}x "
                  f"{row['max_abs_diff']:>12.2e}")
        if "matmul" in rows:
            mm = r["flops"] / rows["matmul"]["time"] / 1e9
            ours = r["flops"] / rows["roboart"]["time"] / 1e9
            print(f"{'torch.mm fp32 (rate)':<24} {rows['matmul']['time']:>8.3f} "
                  f"{np.median(rows['matmul']['times']):>9.3f} {'':>9} {mm:>8.1f}")
            print(f"roboart achieves {100 * ours / mm:.0f}% of the measured fp32 matrix-product rate")
    print("\n(vs FAISS = FAISS time / method time: > 1 is faster than FAISS; peak/emb = peak RSS above "
          "the post-import baseline / embeddings' bytes)")


if __name__ == "__main__":
    main()
