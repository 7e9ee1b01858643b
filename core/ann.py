"""Approximate nearest-neighbour candidates over S_nom (FAISS), for |S_nom| where exact kNN is slow.

``KNNScorer(index=...)`` (config field ``scoring.index`` / ``policies[].index``) picks the search:

- ``"exact"``: the scorer's own exact search (``core/scoring.py``).
- ``"ivf-flat"``: FAISS ``IndexIVFFlat``. k-means splits S_nom into ``nlist`` cells; a query looks
  at the rows of the ``nprobe`` cells nearest to it. Holds a float32 copy of the nominal rows (1x
  their size; 1.4x measured at 1M, FAISS's lists grow by doubling). Searched cell by cell here
  (``_by_cell``), not by FAISS's per-query scan.
- ``"ivf-sq8"``: the same cells, each row stored as one byte per dimension (FAISS
  ``IndexIVFScalarQuantizer``, 8 bit: codes 0.25x the float32 size, 0.48x measured at 1M); the
  ``refine`` * k best decoded candidates are re-ranked exactly. The memory-light choice.
- ``"ivf-pq"``: FAISS ``IndexIVFPQ``: the same cells, each row ``pq_m`` product-quantiser bytes
  (N * (pq_m + 8) bytes); the ``refine`` * k best candidates are re-ranked exactly. On embeddings
  like the sample policies' (a few strong directions, neighbours far closer than the spread) its
  codes cannot tell neighbours apart: recall@5 0.75 at 10k rows, 0.31 at 100k (refine 10,
  README_scale.md). Prefer ivf-sq8.
- ``"hnsw"``: FAISS ``IndexHNSWFlat``: a graph of ``m`` neighbours per row, searched with a beam
  of ``ef_search``. Fast queries, a build 25x slower than ivf-flat's (35 s for 100k x 512 on 2 cores).
- ``"auto"`` (the default): exact below ``min_rows`` rows of S_nom (``AUTO_MIN_ROWS``, measured
  in benchmarks/README_scale.md), ivf-flat from there; exact, with a warning, where faiss is not
  installed.

An index here only *proposes* candidate rows: the scorer re-ranks them with the exact distance
from the raw nominal rows, in the exact search's arithmetic. A query whose k true neighbours are
among the candidates therefore gets the exact score; a neighbour the index misses can only raise
a score (a more distant row takes its place). Scores of S_val and of the factors must come from
the same index, so that tau shifts with them (``Detector`` and the score stage see to that).

Memory: S_nom is read in chunks (``CHUNK_BYTES``) that are converted to float32, normalised (cosine)
and added one at a time, so a memory-mapped S_nom (``np.load(path, mmap_mode="r")``, float32 or
float16) is never copied whole; the k-means trains on a seeded sample of ``train_size`` rows.
Cosine search is inner product on unit rows; Euclidean is FAISS's L2.

faiss is imported only when an approximate index is built: ``pip install 'roboart[ann]'``.
"""
from __future__ import annotations

import math
import warnings
from typing import Any, Callable, Mapping

import numpy as np

from .embedding_blocks import _COPY_BYTES, ScoringError, _spans
from .validate import Fail, check_int

INDEXES = ("auto", "exact", "ivf-flat", "ivf-sq8", "ivf-pq", "hnsw")  # the names of config field scoring.index
APPROXIMATE = INDEXES[2:]
# "auto" searches exactly below this many rows of S_nom (after n_nom). Measured on 2 busy cores at
# D 512, 10k queries (benchmarks/README_scale.md): exact 3.8 s / ivf-flat 2.5 s at 10k rows, exact
# 28 s / ivf-flat 4.9 s at 100k: below 50k exact costs seconds and approximates nothing.
AUTO_MIN_ROWS = 50_000
CHUNK_BYTES = _COPY_BYTES  # rows added to an index per chunk (64 MiB of float32)
_QUERY_ROWS = 8192         # queries per search call
_SIMS = 1 << 22            # at most this many similarities (16 MiB) per cell-by-cell product

_IVF = ("nlist", "nprobe", "niter", "train_size")
# index -> the integer parameters it takes (each >= 1; None or absent = derived from |S_nom|, _defaults)
PARAMS: dict[str, tuple[str, ...]] = {
    "exact": (),
    "auto": ("min_rows",) + _IVF,          # above min_rows: ivf-flat with these
    "ivf-flat": _IVF,
    "ivf-sq8": _IVF + ("refine",),
    "ivf-pq": _IVF + ("pq_m", "refine"),
    "hnsw": ("m", "ef_construction", "ef_search"),
}


def check_index(index: Any, params: Mapping[str, Any] | None, fail_index: Fail,
                fail_param: Callable[[str], Fail]) -> tuple[str, dict[str, int]]:
    """(index, params) checked: a known index and, for it, known integer parameters >= 1.

    ``fail_index`` / ``fail_param(name)`` build the caller's error naming the field (a scorer's
    argument or a config field such as ``scoring.index_params.nprobe``).
    """
    if not isinstance(index, str) or index not in INDEXES:
        raise fail_index(f"must be one of {', '.join(INDEXES)}, got {index!r}")
    if params is None:
        return index, {}
    if not isinstance(params, Mapping):
        raise fail_param("")(f"must be a table of integers, got {params!r}")
    known = PARAMS[index]
    out = {}
    for name, value in params.items():
        if name not in known:
            takes = f"it takes {', '.join(known)}" if known else "it takes none"
            raise fail_param(str(name))(f"is not a parameter of index {index!r} ({takes})")
        out[name] = check_int(value, fail_param(name), minimum=1)
    return index, out


def faiss_or_error(index: str):
    """The faiss module, or one line saying which extra installs it."""
    try:
        import faiss
    except ImportError:
        raise ScoringError(f"index {index!r} (approximate nearest-neighbour search) needs the package "
                           f"'faiss-cpu': install it with pip install 'roboart[ann]'") from None
    return faiss


def resolve_index(index: str, n_rows: int, params: Mapping[str, int] | None = None) -> tuple[str, dict[str, int]]:
    """(search, its params) that an index name means for an S_nom of ``n_rows`` rows: "auto" becomes
    "exact" (no params) or "ivf-flat" (its params, without ``min_rows``); other names stay."""
    params = dict(params or {})
    if index != "auto":
        return index, params
    min_rows = params.pop("min_rows", AUTO_MIN_ROWS)
    if n_rows < min_rows:
        return "exact", {}
    try:
        import faiss  # noqa: F401
    except ImportError:
        warnings.warn(f"|S_nom| = {n_rows} rows: index 'auto' would search approximately, but faiss is not "
                      f"installed (pip install 'roboart[ann]'); searching exactly", UserWarning, stacklevel=3)
        return "exact", {}
    return "ivf-flat", params


def _pq_m(dim: int) -> int:
    """The largest divisor of D that is at most D / 8 (one code byte per 8 dimensions or more)."""
    top = max(1, dim // 8)
    return next(m for m in range(top, 0, -1) if dim % m == 0)


def _defaults(index: str, n_rows: int, dim: int, params: Mapping[str, int]) -> dict[str, int]:
    """Every parameter of ``index``, the given ones kept, the others derived from |S_nom| and D.

    IVF: nlist ~ sqrt(N) / 4 cells (250 at 1M rows; the cell-by-cell search makes few large cells
    cheap, and building costs N * nlist products), nprobe = nlist / 40 but at least 6 (2.4% of the
    cells at 1M: recall@5 0.999 on embeddings shaped like the sample policies', README_scale.md),
    k-means on 64 rows per cell, 10 iterations.
    """
    p = dict(params)
    if index == "hnsw":
        return {"m": 32, "ef_construction": 80, "ef_search": 128, **p}
    nlist = p.get("nlist") or max(1, min(int(round(math.sqrt(n_rows) / 4)), n_rows // 39))
    out = {"nlist": nlist, "nprobe": max(6, int(round(nlist / 40))), "niter": 10,
           "train_size": min(n_rows, 64 * nlist), **p}
    out["nprobe"] = min(out["nprobe"], nlist)
    if index == "ivf-sq8":
        out = {"refine": 4, **out}
    if index == "ivf-pq":
        out = {"pq_m": _pq_m(dim), "refine": 10, **out}
    return out


class ANNIndex:
    """A FAISS index over the nominal rows; ``candidates`` proposes near rows for each query.

    Parameters: ``index`` (one of ``APPROXIMATE``), ``params`` (checked by ``check_index``),
    ``metric`` ("cosine" or "euclidean"), ``seed`` (k-means initialisation and training sample).
    After ``build``: ``params_`` (every parameter, defaults filled in), ``n_rows_``.
    """

    def __init__(self, index: str, params: Mapping[str, int], metric: str, seed: int = 0):
        self.index = index
        self.params = dict(params)
        self.metric = metric
        self.seed = seed

    def _unit_block(self, X: np.ndarray, a: int, b: int, norms) -> np.ndarray:
        """Rows a:b of X as a float32 C-contiguous copy, divided by their norms for cosine."""
        block = np.array(X[a:b], dtype=np.float32, order="C")    # (b - a, D), a copy
        if self.metric == "cosine":
            block /= norms[a:b, None]
        return block

    def build(self, X: np.ndarray, norms: np.ndarray, chunk_rows: int | None = None) -> "ANNIndex":
        """Train (IVF) and fill the index from X ((N, D), any float dtype, a memmap included) in chunks.

        ``norms``: (N,) float32 row norms of X (the scorer's: cosine rows are divided by them).
        """
        faiss = faiss_or_error(self.index)
        n, dim = X.shape
        p = _defaults(self.index, n, dim, self.params)
        norms = np.asarray(norms, dtype=np.float32)                   # (N,)
        index = self._empty(faiss, n, dim, p)
        if self.index != "hnsw":
            rng = np.random.default_rng(self.seed)
            n_train = max(p["nlist"], min(n, p["train_size"]))
            sample = np.sort(rng.choice(n, size=n_train, replace=False)) if n_train < n else np.arange(n)
            train = np.array(X[sample], dtype=np.float32, order="C")     # (n_train, D)
            if self.metric == "cosine":
                train /= norms[sample, None]
            index.train(train)
            del train
            index.nprobe = min(p["nprobe"], p["nlist"])
        rows = chunk_rows or max(1, CHUNK_BYTES // (4 * max(1, dim)))
        for a, b in _spans(n, rows):
            index.add(self._unit_block(X, a, b, norms))               # one chunk in memory at a time
        self._index = index
        self._cells = self._cell_views(faiss, index) if self.index in ("ivf-flat", "ivf-sq8") else None
        self.params_ = p
        self.n_rows_ = int(n)
        return self

    def _empty(self, faiss, n: int, dim: int, p: Mapping[str, int]):
        """The untrained FAISS index for ``self.index`` with parameters p; errors a user can cause."""
        metric = faiss.METRIC_INNER_PRODUCT if self.metric == "cosine" else faiss.METRIC_L2
        if self.index == "hnsw":
            index = faiss.IndexHNSWFlat(dim, p["m"], metric)
            index.hnsw.efConstruction = p["ef_construction"]
            return index
        if p["nlist"] > n:
            raise ScoringError(f"index {self.index!r}: nlist = {p['nlist']} cells is more than |S_nom| = {n} rows")
        quantizer = faiss.IndexFlatIP(dim) if self.metric == "cosine" else faiss.IndexFlatL2(dim)
        if self.index == "ivf-flat":
            index = faiss.IndexIVFFlat(quantizer, dim, p["nlist"], metric)
        elif self.index == "ivf-sq8":
            # by residual: a row's offset from its cell's centre is coded, 256 levels over the
            # residuals' range per dimension (finer than over the rows' own range)
            index = faiss.IndexIVFScalarQuantizer(quantizer, dim, p["nlist"], faiss.ScalarQuantizer.QT_8bit, metric)
            index.by_residual = True           # _decode adds the cell's centre back
        else:
            if dim % p["pq_m"]:
                raise ScoringError(f"index 'ivf-pq': pq_m = {p['pq_m']} does not divide D = {dim}")
            if n < 256:
                raise ScoringError(f"index 'ivf-pq' needs |S_nom| >= 256 rows (256 codes per sub-quantiser), got {n}")
            index = faiss.IndexIVFPQ(quantizer, dim, p["nlist"], p["pq_m"], 8, metric)
            index.pq.cp.seed, index.pq.cp.niter = self.seed, p["niter"]
            index.pq.cp.min_points_per_centroid = 1   # few rows: train anyway, without FAISS's warning
        index.cp.seed, index.cp.niter = self.seed, p["niter"]
        index.cp.min_points_per_centroid = 1
        return index

    def _cell_views(self, faiss, index) -> list:
        """The inverted lists of ivf-flat / ivf-sq8 as views of FAISS's own memory (no copy): per
        cell None (empty) or (codes: (n_l, D) float32 rows or (n_l, D) uint8 codes, ids (n_l,) int64,
        offset (n_l,): 0 for inner product, -|y|^2 / 2 for L2, so that the largest x.y + offset is
        the nearest row)."""
        import torch

        inv, size = index.invlists, index.code_size
        self._centres = torch.from_numpy(index.quantizer.reconstruct_n(0, index.nlist))   # (nlist, D)
        views = []
        for cell in range(index.nlist):
            n_l = inv.list_size(cell)
            if n_l == 0:
                views.append(None)
                continue
            codes = faiss.rev_swig_ptr(inv.get_codes(cell), n_l * size).reshape(n_l, size)
            ids = torch.from_numpy(faiss.rev_swig_ptr(inv.get_ids(cell), n_l).view(np.int64))
            rows = self._decode(codes, cell)                           # (n_l, D) float32
            offset = torch.zeros(n_l) if self.metric == "cosine" else rows.square().sum(1).mul_(-0.5)
            views.append((codes, ids, offset))
        return views

    def _decode(self, codes: np.ndarray, cell: int):
        """A cell's codes -> (n_l, D) float32 rows: a view for ivf-flat, decoded for ivf-sq8."""
        import torch

        if self.index == "ivf-flat":
            return torch.from_numpy(codes.view(np.float32))
        return torch.from_numpy(self._index.sq.decode(codes)).add_(self._centres[cell])

    def n_candidates(self, k: int) -> int:
        """Candidates to re-rank for k neighbours: refine * k for the lossy codes (ivf-sq8, ivf-pq), else k."""
        return k * self.params_.get("refine", 1)

    def candidates(self, Q: np.ndarray, q_norms: np.ndarray, n_candidates: int) -> np.ndarray:
        """(nq, c) int64 rows of S_nom near each query (c = min(n_candidates, N)); -1 where none."""
        c = min(int(n_candidates), self.n_rows_)
        if self.index == "hnsw":
            self._index.hnsw.efSearch = max(self.params_["ef_search"], c)
        q_norms = np.asarray(q_norms, dtype=np.float32)                 # (nq,)
        out = np.empty((Q.shape[0], c), dtype=np.int64)
        for a, b in _spans(Q.shape[0], _QUERY_ROWS):
            q = self._unit_block(Q, a, b, q_norms)                        # (q, D) float32
            out[a:b] = self._by_cell(q, c) if self._cells is not None else self._index.search(q, c)[1]
        return out

    def _by_cell(self, q: np.ndarray, c: int) -> np.ndarray:
        """ivf-flat's and ivf-sq8's search, cell by cell: the queries probing a cell are scored against
        its rows in one matrix product (FAISS's own search scans each probed cell once per query,
        memory-bound: 4-5x slower on 2 cores at 1M x 512, benchmarks/README_scale.md). Same
        candidates as FAISS's search up to ties: the c best rows of each probed cell, then the c
        best of those."""
        import torch

        nprobe = self._index.nprobe
        _, probe = self._index.quantizer.search(q, nprobe)            # (q, nprobe) cells, -1 = none
        flat = probe.ravel()                                           # (q * nprobe,) one per (query, cell)
        order = np.argsort(flat, kind="stable")
        bounds = np.searchsorted(flat[order], np.arange(len(self._cells) + 1))
        keys = torch.full((len(flat), c), -np.inf)                     # (q * nprobe, c)
        ids = torch.full((len(flat), c), -1, dtype=torch.int64)
        qt = torch.from_numpy(q)
        with torch.inference_mode():
            for cell, view in enumerate(self._cells):
                lo, hi = bounds[cell], bounds[cell + 1]
                if view is None or lo == hi:
                    continue
                codes, row_ids, offset = view
                rows = self._decode(codes, cell)                       # (n_l, D) float32
                kk = min(c, rows.shape[0])
                step = max(1, _SIMS // rows.shape[0])                  # pairs per product: bounded block
                for a in range(lo, hi, step):
                    pairs = torch.from_numpy(order[a:min(hi, a + step)])   # (m,) (query, cell) pairs
                    sims = torch.addmm(offset[None, :], qt[pairs // nprobe], rows.T)   # (m, n_l)
                    best, pos = torch.topk(sims, kk, dim=1)
                    keys[pairs, :kk] = best
                    ids[pairs, :kk] = row_ids[pos]
            keys, ids = keys.view(-1, nprobe * c), ids.view(-1, nprobe * c)    # (q, nprobe * c)
            _, pos = torch.topk(keys, c, dim=1)
            return torch.gather(ids, 1, pos).numpy()
