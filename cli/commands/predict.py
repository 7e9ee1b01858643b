"""``roboart predict | evaluate | ablate``: the method on embeddings a user brings as .npy files.

    roboart predict --nominal N.npy --val V.npy --factor NAME=F.npy [--factor ...] --r-nom R --k K
                    [--n-nom M --seed S] [--score knn-cosine|knn-euclidean|mahalanobis]
                    [--threshold conformal|empirical] [--index auto|exact|ivf-flat|ivf-sq8|ivf-pq|hnsw
                    --index-param NAME=INT ...] --out pred.json
    roboart evaluate --predictions pred.json --truth truth.json --out eval.json
    roboart ablate --nominal N.npy --val V.npy --factor NAME=F.npy ... --truth truth.json --r-nom R
                   [--ks 1,5,10,25,50,100] [--n-noms 200,500,1000,2000,3000] [--out ablation.json]

Arrays are read with ``allow_pickle=False`` and ``mmap_mode="r"`` (no copy into memory). JSON is
written strictly (no NaN/Infinity): an infinite tau is ``"tau": null`` with ``"tau_infinite": true``.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import sys
import warnings
from pathlib import Path

from . import COMMON
from roboart.core.errors import RoboartError

DEFAULT_KS = "1,5,10,25,50,100"          # appendix D's grid
DEFAULT_N_NOMS = "200,500,1000,2000,3000"


def register(sub) -> None:
    from roboart.core.ann import INDEXES
    from roboart.core.conformal import THRESHOLDS
    from roboart.core.scoring import SCORES

    p = sub.add_parser("predict", parents=[COMMON], help="predict per-factor success from embeddings (.npy)")
    _embedding_args(p)
    p.add_argument("--k", type=int, required=True, help="neighbours averaged in the kNN score")
    p.add_argument("--n-nom", type=int, default=None, help="subsample S_nom to this many rows (seeded)")
    p.add_argument("--score", choices=SCORES, default="knn-cosine")
    p.add_argument("--threshold", choices=THRESHOLDS, default="conformal",
                   help="eq. 4 conformal quantile (default) or the plain empirical quantile")
    p.add_argument("--ci-level", type=float, default=0.95, help="Wilson interval level")
    p.add_argument("--index", choices=INDEXES, default="auto",
                   help="kNN search: exact, or FAISS approximate (the ann extra); auto = exact for a small S_nom")
    p.add_argument("--index-param", action="append", default=[], metavar="NAME=INT",
                   help="a knob of --index, e.g. nprobe=32 (repeat per knob)")
    p.add_argument("--out", required=True, help="pred.json")
    p.set_defaults(func=cmd_predict)

    e = sub.add_parser("evaluate", parents=[COMMON], help="compare pred.json with real trials (truth.json)")
    e.add_argument("--predictions", required=True)
    e.add_argument("--truth", required=True)
    e.add_argument("--out", required=True, help="eval.json")
    e.set_defaults(func=cmd_evaluate)

    a = sub.add_parser("ablate", parents=[COMMON], help="Spearman rho / error over k x |S_nom| (appendix D)")
    _embedding_args(a)
    a.add_argument("--truth", required=True)
    a.add_argument("--ks", default=DEFAULT_KS, help=f"comma-separated k values (default {DEFAULT_KS})")
    a.add_argument("--n-noms", default=DEFAULT_N_NOMS, help=f"comma-separated |S_nom| (default {DEFAULT_N_NOMS})")
    a.add_argument("--score", choices=SCORES, default="knn-cosine")
    a.add_argument("--threshold", choices=THRESHOLDS, default="conformal")
    a.add_argument("--out", default=None, help="ablation.json")
    a.set_defaults(func=cmd_ablate)


def _embedding_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--nominal", required=True, help="S_nom embeddings, (N, D) .npy")
    p.add_argument("--val", required=True, help="S_val embeddings, (n_val, D) .npy")
    p.add_argument("--factor", action="append", default=[], metavar="NAME=F.npy",
                   help="edited-observation embeddings of one factor (repeat per factor)")
    p.add_argument("--r-nom", type=float, required=True, help="nominal success rate R_nom in (0, 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the S_nom subsample")


# ------------------------------------------------------------------------------------------
# input
# ------------------------------------------------------------------------------------------


def load_embeddings(path: str, what: str):
    """A 2-D float array from .npy, memory-mapped, never unpickled; errors name the file."""
    import numpy as np

    p = Path(path)
    if not p.is_file():
        raise RoboartError(f"{what}: no such file: {path}")
    try:
        arr = np.load(p, allow_pickle=False, mmap_mode="r")
    except ValueError as exc:
        raise RoboartError(f"{what}: {path} is not a plain .npy array ({exc})") from None
    except Exception as exc:
        raise RoboartError(f"{what}: cannot read {path} as .npy ({type(exc).__name__}: {exc})") from None
    if not isinstance(arr, np.ndarray):
        raise RoboartError(f"{what}: {path} holds an archive, not one array")
    if arr.ndim != 2:
        raise RoboartError(f"{what}: {path} has shape {arr.shape}; expected (rows, D)")
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise RoboartError(f"{what}: {path} has dtype {arr.dtype}; expected float32")
    return arr


def parse_factors(items: list[str]) -> dict[str, str]:
    if not items:
        raise RoboartError("give at least one --factor NAME=F.npy")
    out: dict[str, str] = {}
    for item in items:
        name, sep, path = item.partition("=")
        name, path = name.strip(), path.strip()
        if not sep or not name or not path:
            raise RoboartError(f"--factor expects NAME=PATH, got {item!r}")
        if name in out:
            raise RoboartError(f"--factor {name!r} given twice")
        out[name] = path
    return out


def _load_all(args):
    paths = parse_factors(args.factor)
    nominal = load_embeddings(args.nominal, "--nominal")
    val = load_embeddings(args.val, "--val")
    factors = {n: load_embeddings(p, f"--factor {n}") for n, p in paths.items()}
    dim = nominal.shape[1]
    checks = [("--val", val, args.val)] + [(f"--factor {n}", factors[n], p) for n, p in paths.items()]
    for what, arr, path in checks:
        if arr.shape[1] != dim:
            raise RoboartError(f"{what}: {path} has D = {arr.shape[1]} but --nominal has D = {dim}")
    if val.shape[0] == 0:
        raise RoboartError(f"--val: {args.val} has no rows")
    return nominal, val, factors


def _check_r_nom(r_nom: float) -> None:
    if not (0.0 < r_nom < 1.0):
        raise RoboartError(f"--r-nom must lie strictly between 0 and 1, got r_nom = {r_nom}")


def read_json(path: str, what: str) -> dict:
    p = Path(path)
    if not p.is_file():
        raise RoboartError(f"{what}: no such file: {path}")
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise RoboartError(f"{what}: {path} is not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    except UnicodeDecodeError:
        raise RoboartError(f"{what}: {path} is not UTF-8 text") from None


def write_json(path: str, doc: dict, what: str = "--out") -> None:
    """Write ``doc`` to ``path`` whole or not at all (tmp file, then rename); any OS error is one
    line naming ``what``, and the tmp file never stays behind."""
    p = Path(path)
    if p.is_dir():
        raise RoboartError(f"{what}: {path} is a directory; name a file such as {p / 'out.json'}")
    text = json.dumps(doc, indent=2, allow_nan=False) + "\n"
    tmp = p.with_name(p.name + ".tmp")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(p)  # never a half-written file
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise RoboartError(f"{what}: cannot write {path} ({exc.strerror or type(exc).__name__})") from None


def _index_params(pairs: list[str]) -> dict[str, int]:
    """--index-param NAME=INT ... as a dict (the scorer checks names and values)."""
    out = {}
    for pair in pairs:
        name, _, value = pair.partition("=")
        try:
            out[name.strip()] = int(value)
        except ValueError:
            raise RoboartError(f"--index-param expects NAME=INT, got {pair!r}") from None
    return out


def _ints(text: str, flag: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise RoboartError(f"{flag} expects comma-separated integers, got {text!r}") from None
    if not values or min(values) < 1:
        raise RoboartError(f"{flag} expects positive integers, got {text!r}")
    return values


# ------------------------------------------------------------------------------------------
# commands
# ------------------------------------------------------------------------------------------


def cmd_predict(args) -> int:
    from roboart.core.detector import Detector

    _check_r_nom(args.r_nom)
    nominal, val, factors = _load_all(args)
    detector = Detector(score=args.score, k=args.k, n_nom=args.n_nom, threshold=args.threshold, seed=args.seed,
                        ci_level=args.ci_level, index=args.index,
                        index_params=_index_params(args.index_param)).fit(nominal)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        detector.conformalize(val, args.r_nom)
    for w in caught:  # e.g. tau = +inf: too few validation scores for R_nom (always shown)
        print(f"roboart: warning: {w.message}", file=sys.stderr)
    preds = detector.predict(factors)
    doc = preds.to_json({
        "r_nom": args.r_nom, "k": args.k, "n_val": detector.n_val_, "score": args.score,
        "threshold": args.threshold, "rank": detector.rank_, "n_nom": detector.n_nom_,
        "seed": args.seed, "dim": detector.dim_, "index": detector.index_,
    })
    write_json(args.out, doc)
    if not args.quiet:
        print(format_predictions(doc))
        print(f"wrote {args.out}")
    return 0


def format_predictions(doc: dict) -> str:
    tau = "+inf" if doc.get("tau_infinite") else f"{doc['tau']:.4g}"
    lines = [f"tau = {tau} (R_nom {doc['r_nom']}, n_val {doc['n_val']}, k {doc['k']}, score {doc.get('score')})",
             f"{'factor':<20} {'n':>5} {'anomaly':>8} {'success':>8}  {'interval':<13}"]
    for name in doc["ranking"] + doc.get("unranked", []):
        f = doc["factors"][name]
        if f.get("empty"):
            lines.append(f"{name:<20} {0:>5} {'-':>8} {'-':>8}  (no observations)")
        else:
            lines.append(f"{name:<20} {f['n_kept']:>5} {f['anomaly_rate']:>8.2f} {f['predicted_success']:>8.2f}  "
                         f"[{f['ci_low']:.2f}, {f['ci_high']:.2f}]")
    return "\n".join(lines)


def cmd_evaluate(args) -> int:
    from roboart.core.evaluate import evaluate

    result = evaluate(read_json(args.predictions, "--predictions"), read_json(args.truth, "--truth"))
    write_json(args.out, result)
    if not args.quiet:
        rho = "undefined" if result["spearman"] is None else f"{result['spearman']:.3f}"
        print(f"Spearman rho {rho}, mean abs error {result['mean_abs_error']:.3f} over {result['n_factors']} factors")
        print(_more_metrics(result))
        if result["missing"]:
            print(f"not compared (missing on one side): {', '.join(result['missing'])}")
        print(f"wrote {args.out}")
    return 0


def _more_metrics(result: dict) -> str:
    """Pearson, Kendall tau and MMRV with their bootstrap intervals, and the truth's noise floor."""
    iv = result.get("intervals") or {}

    def one(key: str, label: str) -> str:
        v = result.get(key)
        text = f"{label} {'undefined' if v is None else format(v, '.3f')}"
        if iv.get(key):
            text += f" [{iv[key][0]:.3f}, {iv[key][1]:.3f}]"
        return text

    parts = [one("spearman", "rho"), one("pearson", "Pearson r"), one("kendall_tau", "Kendall tau"),
             one("mmrv", "MMRV"), one("mean_abs_error", "error")]
    line = "; ".join(parts) + " (95% bootstrap over factors)"
    floor = result.get("noise_floor")
    if floor:
        line += (f"; noise floor of the truth ({', '.join(map(str, floor['trials']))} trials): error "
                 f"{floor['mean_abs_error']:.3f}, rho {floor['spearman']:.2f}")
    return line


def cmd_ablate(args) -> int:
    from roboart.core.evaluate import ablation_grid, format_ablation

    _check_r_nom(args.r_nom)
    ks, n_noms = _ints(args.ks, "--ks"), _ints(args.n_noms, "--n-noms")
    truth = read_json(args.truth, "--truth")
    nominal, val, factors = _load_all(args)
    rows = ablation_grid(nominal, val, factors, truth, ks, n_noms, args.r_nom, seed=args.seed,
                         score=args.score, threshold=args.threshold, quiet=args.quiet)
    if args.out:
        write_json(args.out, {"r_nom": args.r_nom, "score": args.score, "threshold": args.threshold,
                              "seed": args.seed, "ks": ks, "n_noms": n_noms, "rows": rows})
    if not args.quiet:
        print(format_ablation(rows))
        if args.out:
            print(f"wrote {args.out}")
    return 0
