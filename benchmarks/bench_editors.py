"""Procedural editor throughput per category, at the sim cell's 96x96 and at 224x224.

Peer: writing the same image as a PNG (what the run store does with every candidate, compress_level=1).
A ratio > 1 means one edit costs more than storing it. The heuristic critic's time per candidate is
reported too. Images are the synthetic sim-like scenes of tests/core/http_fakes.py.

    python benchmarks/bench_editors.py [--repeat 20] [--sizes 96 224]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "core"))
from http_fakes import scene  # noqa: E402

from roboart.core.critics import CRITICS  # noqa: E402
from roboart.core.editors import EDITORS  # noqa: E402
from roboart.core.factors import FactorLibrary  # noqa: E402
from roboart.core.observations import Instruction  # noqa: E402
from roboart.core.png import encode_png  # noqa: E402

FACTORS = {"lighting": "light_red", "background": "mat_blue", "distractor (large)": "trash_can_black",
           "distractor (small)": "candle", "person": "person", "geometry": "table_height"}


def per_second(fn, repeat: int) -> float:
    fn()  # warm up
    t = time.perf_counter()
    for _ in range(repeat):
        fn()
    return repeat / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--sizes", type=int, nargs="+", default=[96, 224])
    args = ap.parse_args()
    lib = FactorLibrary.load()
    editor, critic = EDITORS.create("procedural"), CRITICS.create("heuristic")
    print(f"{'size':>5} {'category':<20} {'images/s':>9} {'png/s':>9} {'edit/png':>9} {'critic ms/cand':>15}")
    for size in args.sizes:
        img, kp = scene(size=size)
        inst = Instruction("overhead", kp)

        def png() -> None:
            encode_png(img)

        png_rate = per_second(png, args.repeat * 4)
        for category, name in FACTORS.items():
            factor = lib[name]
            seeds = iter(range(10 ** 9))
            # images per second: one call makes the paper's 4 candidates (the mat is found once per call)
            rate = 4 * per_second(lambda: editor.edit(img, factor, "overhead", 4, next(seeds), inst), args.repeat)
            cands = [c.image for c in editor.edit(img, factor, "overhead", 4, 0, inst)]
            ctx = {"factor": factor, "camera": "overhead", "keypoint": kp}
            judge_rate = per_second(lambda: critic.judge(img, cands, factor.instruction, ctx), max(2, args.repeat // 4))
            print(f"{size:>5} {category:<20} {rate:>9.1f} {png_rate:>9.1f} {png_rate / rate:>9.2f} "
                  f"{1000 / judge_rate / len(cands):>15.2f}")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
