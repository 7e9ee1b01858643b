"""kNN cosine scoring at large |S_nom|: exact vs the approximate indexes of core/ann.py (FAISS).

    OMP_WAIT_POLICY=PASSIVE python benchmarks/bench_scale.py           # |S_nom| 10k, 100k, 1M (~15 min)
    OMP_WAIT_POLICY=PASSIVE python benchmarks/bench_scale.py --quick   # |S_nom| 5k, 20k, 2000 queries (~1 min)

Cases: |S_nom| 10k, 100k, 1M at D 512; 10k queries (2000 held-out nominal = S_val, 8 factors x
1000); k 5. Methods: exact and every approximate index at |S_nom| <= 100k; above, exact, ivf-flat
and ivf-sq8 (``--methods-large``: ivf-pq and hnsw take minutes to build 1M rows on 2 cores).
One JSON line per (case, method) on stdout, then a summary table.

Data: not isotropic random vectors (on which ANN recall says little) but a generator calibrated
on the sample policies' own embeddings: the diffusion policy's (D 1152) embeddings of the shipped
S_nom and S_val (sample_data/observations, 1150 observations; ``--calibration A.npy,B.npy`` takes
any other (n, D) embeddings instead, e.g. a run store's of several timesteps). Their rows are
L2-normalised; with m their mean and the principal components of the centred rows:
- the first r1 coordinates (99% of the variance; 12 for the diffusion policy) follow a Gaussian
  mixture fitted to them (scikit-learn, 16 full-covariance components: the BIC's choice),
- the next 511 - r1 coordinates are independent Gaussians with the measured variances (the real
  spectrum, which decays by 10 orders of magnitude),
- mean and coordinates are laid onto a random orthonormal basis of R^512 (a projection to D 512
  that keeps the spectrum).
A factor is the same mixture with every sample shifted by delta_f times the mean within-component
standard deviation along its own random direction in the r1 mixture coordinates (delta_f from 0.1
to 1.5: anomaly rates from about 0.3 to 1). tau is the conformal threshold (R_nom 0.7) of the
held-out nominal scores of each method: every method is calibrated with its own scores.

Each (case, method) runs in a fresh subprocess that memory-maps the float32 .npy of S_nom
(``np.load(mmap_mode="r")``: S_nom is never loaded whole) and times ``KNNScorer(k=5,
index=METHOD).fit`` and ``.kneighbors`` of all queries (wall time, and the process's CPU time: on a
machine shared with other jobs the wall time depends on their load, printed with each row).
Peak memory, above the RSS after imports and a warm-up on toy data: ``peak_rss`` is the kernel's
high-water mark (VmHWM), which includes the memory-mapped file's pages (page cache the kernel may
drop; at 1M rows they alone are 2 GB);
``peak_anon`` is the peak of the process's anonymous memory (RssAnon, sampled every 10 ms by a
thread): what it really allocates (FAISS's copies and codes, buffers). Reported against the
embeddings' bytes (N x 512 x 4).
Compared with the exact method of the same case: recall@k (share of the exact k neighbours found),
max |score - exact score|, and the largest difference in any factor's anomaly rate.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SIZES = (10_000, 100_000, 1_000_000)
QUICK_SIZES = (5_000, 20_000)
METHODS = ("exact", "ivf-flat", "ivf-sq8", "ivf-pq", "hnsw")
METHODS_LARGE = ("exact", "ivf-flat", "ivf-sq8")   # above LARGE rows
LARGE = 100_000
DIM, K, R_NOM = 512, 5, 0.7
SHIFTS = (0.1, 0.2, 0.3, 0.45, 0.6, 0.8, 1.0, 1.5)   # delta_f per factor, in within-component std


def _status_kib(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise RuntimeError(field)


# ------------------------------------------------------------------------------------------
# calibrated generator
# ------------------------------------------------------------------------------------------


def calibration_embeddings(paths: str | None) -> tuple[np.ndarray, str]:
    """(n, D) real embeddings and where they came from."""
    if paths:
        X = np.concatenate([np.load(p, mmap_mode="r") for p in paths.split(",")])
        return np.asarray(X, dtype=np.float64), paths
    from roboart.core.observations import ObservationSet
    from roboart.sim.policies import PolicyCheckpointEmbedder

    emb = PolicyCheckpointEmbedder(ROOT / "sample_data" / "policies" / "diffusion")
    rows = [emb.embed(list(ObservationSet(ROOT / "sample_data" / "observations" / s))) for s in ("nominal", "val")]
    return np.concatenate(rows).astype(np.float64), "diffusion policy, sample_data/observations/{nominal,val}"


class Generator:
    """Samples of D = 512 embeddings shaped like the calibration set (see the module docstring)."""

    def __init__(self, real: np.ndarray, seed: int = 0):
        from sklearn.mixture import GaussianMixture

        unit = real / np.linalg.norm(real, axis=1, keepdims=True)          # (n, D_real)
        mean = unit.mean(0)
        _, s, vt = np.linalg.svd(unit - mean, full_matrices=False)
        var = s ** 2 / len(unit)                                           # component variances
        keep = min(DIM - 1, len(var))
        self.r1 = int(np.searchsorted(np.cumsum(var) / var.sum(), 0.99) + 1)
        coords = (unit - mean) @ vt[: self.r1].T                           # (n, r1)
        self.gmm = GaussianMixture(16, covariance_type="full", random_state=seed, reg_covar=1e-9).fit(coords)
        self.tail_std = np.sqrt(var[self.r1:keep]).astype(np.float32)     # (keep - r1,)
        rng = np.random.default_rng(seed)
        basis = np.linalg.qr(rng.standard_normal((DIM, DIM)))[0].T         # (512, 512) orthonormal rows
        self.mean = (np.linalg.norm(mean) * basis[0]).astype(np.float32)   # (512,)
        self.basis = basis[1: 1 + keep].astype(np.float32)                 # (keep, 512)
        within = np.mean([np.trace(c) / self.r1 for c in self.gmm.covariances_])
        self.unit_shift = float(np.sqrt(within))                           # within-component std
        self.directions = rng.standard_normal((len(SHIFTS), self.r1))
        self.directions /= np.linalg.norm(self.directions, axis=1, keepdims=True)
        self.n_real, self.d_real = real.shape

    def sample(self, n: int, seed: int, factor: int | None = None) -> np.ndarray:
        """(n, 512) float32; ``factor`` = index into SHIFTS for a shifted factor set."""
        rng = np.random.default_rng(seed)
        # GaussianMixture.sample draws from its own random_state: a per-call one keeps sets distinct
        self.gmm.random_state = int(rng.integers(2 ** 31))
        head, _ = self.gmm.sample(n)                                       # (n, r1), grouped by component
        head = head[rng.permutation(n)]
        if factor is not None:
            head = head + SHIFTS[factor] * self.unit_shift * self.directions[factor]
        tail = rng.standard_normal((n, len(self.tail_std)), dtype=np.float32) * self.tail_std
        coords = np.concatenate([head.astype(np.float32), tail], axis=1)   # (n, keep)
        return coords @ self.basis + self.mean                             # (n, 512)


def make_data(folder: Path, n_nom: int, n_val: int, n_per_factor: int, gen: Generator) -> dict:
    """nominal.npy (n_nom, 512) written in chunks, queries.npy (n_val + 8 n_per_factor, 512)."""
    from numpy.lib.format import open_memmap

    nominal = open_memmap(folder / "nominal.npy", mode="w+", dtype=np.float32, shape=(n_nom, DIM))
    chunk = 100_000
    for i, a in enumerate(range(0, n_nom, chunk)):
        b = min(n_nom, a + chunk)
        nominal[a:b] = gen.sample(b - a, seed=1000 + i)
    nominal.flush()
    del nominal
    parts = [gen.sample(n_val, seed=1)] + [gen.sample(n_per_factor, seed=10 + f, factor=f) for f in range(len(SHIFTS))]
    np.save(folder / "queries.npy", np.concatenate(parts))
    return {"n_val": n_val, "n_per_factor": n_per_factor}


# ------------------------------------------------------------------------------------------
# worker: one method on one case, in its own process
# ------------------------------------------------------------------------------------------


class AnonPeak:
    """Peak RssAnon of this process, sampled by a thread every 10 ms."""

    def __init__(self):
        self.peak = _status_kib("RssAnon")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.wait(0.01):
            self.peak = max(self.peak, _status_kib("RssAnon"))

    def stop(self) -> int:
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, _status_kib("RssAnon"))
        return self.peak


def _cpu_s() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def worker(method: str, folder: Path, n_nom: int, k: int) -> dict:
    from roboart.core.scoring import KNNScorer

    rng = np.random.default_rng(1)   # warm-up: thread pools, BLAS and FAISS start-up are not charged
    toy = rng.standard_normal((2000, 32), dtype=np.float32)
    KNNScorer(k=k, index=method).fit(toy).kneighbors(toy[:16])
    base_rss, base_anon = _status_kib("VmRSS"), _status_kib("RssAnon")
    anon = AnonPeak()
    nominal = np.load(folder / "nominal.npy", mmap_mode="r")[:n_nom]   # (n_nom, 512) memmap
    queries = np.load(folder / "queries.npy")
    c0, t0 = _cpu_s(), time.perf_counter()
    scorer = KNNScorer(k=k, index=method).fit(nominal)
    c1, t1 = _cpu_s(), time.perf_counter()
    dist, idx = scorer.kneighbors(queries)
    c2, t2 = _cpu_s(), time.perf_counter()
    peak_anon = anon.stop()
    np.save(folder / f"dist_{method}.npy", dist)
    np.save(folder / f"idx_{method}.npy", idx)
    return {"fit_s": t1 - t0, "search_s": t2 - t1, "time_s": t2 - t0, "fit_cpu_s": c1 - c0, "search_cpu_s": c2 - c1,
            "cpu_s": c2 - c0, "index": scorer.index_,
            "index_params": scorer.index_params_,
            "peak_rss_bytes": (_status_kib("VmHWM") - base_rss) * 1024,
            "peak_anon_bytes": (peak_anon - base_anon) * 1024}


def run_worker(method: str, folder: Path, n_nom: int, k: int, timeout: float) -> dict:
    cmd = [sys.executable, __file__, "--worker", method, "--folder", str(folder), "--n-nom", str(n_nom),
           "--k", str(k)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if out.returncode != 0:
        raise SystemExit(f"{method} worker failed:\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


# ------------------------------------------------------------------------------------------
# comparison with exact
# ------------------------------------------------------------------------------------------


def compare(folder: Path, method: str, n_val: int, n_per_factor: int, k: int) -> dict:
    from roboart.core.conformal import conformal_threshold

    d_ex, i_ex = np.load(folder / "dist_exact.npy"), np.load(folder / "idx_exact.npy")
    d_ap, i_ap = np.load(folder / f"dist_{method}.npy"), np.load(folder / f"idx_{method}.npy")
    # recall@k: found neighbours per query; a tie at the k-th distance may swap equals, so a row
    # counts as found when its distance is within the exact k-th distance
    found = (i_ap[:, :, None] == i_ex[:, None, :]).any(axis=2)                      # (n, k)
    found |= d_ap <= d_ex[:, -1:] + 1e-7
    s_ex, s_ap = d_ex.mean(1), d_ap.mean(1)
    rates = {}
    for name, s in (("exact", s_ex), (method, s_ap)):
        tau = conformal_threshold(s[:n_val], R_NOM)
        rates[name] = [float(np.mean(s[n_val + f * n_per_factor: n_val + (f + 1) * n_per_factor] > tau))
                       for f in range(len(SHIFTS))]
        rates[name + "_tau"] = tau
    diff = np.abs(np.array(rates["exact"]) - np.array(rates[method]))
    return {"recall_at_k": float(found.mean()), "recall_at_k_val": float(found[:n_val].mean()),
            "max_abs_score_diff": float(np.abs(s_ap - s_ex).max()),
            "max_anomaly_rate_diff": float(diff.max()), "tau": rates[method + "_tau"], "tau_exact": rates["exact_tau"],
            "anomaly_rates": rates[method], "anomaly_rates_exact": rates["exact"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="|S_nom| 5k and 20k, 2000 queries")
    ap.add_argument("--sizes", default=None, help="comma-separated |S_nom| (default 10000,100000,1000000)")
    ap.add_argument("--methods", default=",".join(METHODS), help=f"comma-separated (default {','.join(METHODS)})")
    ap.add_argument("--methods-large", default=",".join(METHODS_LARGE),
                    help=f"methods above |S_nom| {LARGE:,} (default {','.join(METHODS_LARGE)})")
    ap.add_argument("--calibration", default=None, help="comma-separated .npy of real (n, D) embeddings")
    ap.add_argument("--timeout", type=float, default=3600, help="seconds per worker")
    ap.add_argument("--tmp", default=None, help="folder for the data (default: the system's temp folder)")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--folder", help=argparse.SUPPRESS)
    ap.add_argument("--n-nom", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--k", type=int, default=K, help=argparse.SUPPRESS)
    args = ap.parse_args()

    if args.worker:
        print(json.dumps(worker(args.worker, Path(args.folder), args.n_nom, args.k)))
        return

    sizes = [int(s) for s in args.sizes.split(",")] if args.sizes else list(QUICK_SIZES if args.quick else SIZES)
    def methods_for(n: int) -> list[str]:
        chosen = [m for m in (args.methods_large if n > LARGE else args.methods).split(",") if m]
        return ["exact"] + [m for m in chosen if m != "exact"]   # exact: the reference of the others
    n_val, n_per_factor = (400, 200) if args.quick else (2000, 1000)
    import faiss
    import torch

    real, source = calibration_embeddings(args.calibration)
    gen = Generator(real)
    print(f"# bench_scale: torch {torch.__version__}, faiss {faiss.__version__}, {os.cpu_count()} CPUs, "
          f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', '(unset)')}; calibration: {source} "
          f"({gen.n_real} x {gen.d_real}, r1 = {gen.r1}); queries {n_val} val + {len(SHIFTS)} x {n_per_factor}",
          flush=True)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_scale_", dir=args.tmp) as tmp:
        folder = Path(tmp)
        make_data(folder, max(sizes), n_val, n_per_factor, gen)
        for n in sizes:
            for method in methods_for(n):
                load = os.getloadavg()[0]
                res = run_worker(method, folder, n, args.k, args.timeout)
                row = {"n_nom": n, "dim": DIM, "n_queries": n_val + len(SHIFTS) * n_per_factor, "k": args.k,
                       "method": method, **res, "emb_bytes": n * DIM * 4, "load_avg_1min": load}
                if method != "exact":
                    row.update(compare(folder, method, n_val, n_per_factor, args.k))
                    exact = next(r for r in rows if r["n_nom"] == n and r["method"] == "exact")
                    row["speedup_vs_exact"] = exact["time_s"] / row["time_s"]
                rows.append(row)
                print(json.dumps(row), flush=True)

    print(f"\n{'|S_nom|':>9} {'method':<9} {'fit s':>7} {'search s':>9} {'total s':>8} {'cpu s':>7} {'vs exact':>8} "
          f"{'rss/emb':>8} {'anon/emb':>8} {'recall@k':>9} {'max|dscore|':>11} {'max|drate|':>10}")
    for r in rows:
        extra = (f"{r['speedup_vs_exact']:>7.1f}x {r['peak_rss_bytes'] / r['emb_bytes']:>8.2f} "
                 f"{r['peak_anon_bytes'] / r['emb_bytes']:>8.2f} {r['recall_at_k']:>9.4f} "
                 f"{r['max_abs_score_diff']:>11.2e} {r['max_anomaly_rate_diff']:>10.4f}"
                 if r["method"] != "exact" else
                 f"{'':>8} {r['peak_rss_bytes'] / r['emb_bytes']:>8.2f} {r['peak_anon_bytes'] / r['emb_bytes']:>8.2f}")
        print(f"{r['n_nom']:>9} {r['method']:<9} {r['fit_s']:>7.2f} {r['search_s']:>9.2f} {r['time_s']:>8.2f} "
              f"{r['cpu_s']:>7.1f} {extra}")
    print("(rss/emb, anon/emb: peak RSS / anonymous memory above the post-import baseline over the embeddings' "
          "bytes; max|drate|: largest |anomaly rate - exact's| over the 8 factors, each method with its own tau)")


if __name__ == "__main__":
    main()
