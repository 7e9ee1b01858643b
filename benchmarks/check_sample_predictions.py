"""Are the sample run's predictions byte-identical to the recorded ones? (the speed work's contract)

    python benchmarks/check_sample_predictions.py [--run RUN_DIR]

Runs ``roboart run core/data/example_run.toml`` into a fresh temporary directory (or reads the
predictions.json of ``--run``) and compares it byte for byte with
``benchmarks/data/sample_predictions.json``, the predictions of the commit before the speed work
(d4abba7; written by ``roboart run`` of this checkout, the checkout's path replaced by ``{ROOT}``
because the truth files' paths are part of ``r_nom_source``), re-recorded at 362540a, whose
evaluation added Pearson, Kendall, MMRV, intervals and the noise floor (every other byte as
d4abba7's). Exit status 0 when identical, 1 with
the first differing line when not. A cold run takes minutes on 2 cores.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = ROOT / "benchmarks" / "data" / "sample_predictions.json"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", default=None, help="a run directory of the example config to check instead of running")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="sample-predictions-") as tmp:
        run = Path(args.run) if args.run else Path(tmp) / "run"
        if not args.run:
            subprocess.run([sys.executable, "-m", "roboart.cli", "run", str(ROOT / "core/data/example_run.toml"),
                            "--out", str(run), "--quiet"], check=True, cwd=ROOT)
        got = (run / "predictions.json").read_text().replace(str(ROOT) + "/", "{ROOT}/")
    want = REFERENCE.read_text()
    if got == want:
        print(f"identical: {run / 'predictions.json'} == {REFERENCE.relative_to(ROOT)}")
        return 0
    for n, (a, b) in enumerate(zip(got.splitlines(), want.splitlines()), 1):
        if a != b:
            print(f"DIFFERENT at line {n}:\n  got:  {a.strip()}\n  want: {b.strip()}")
            break
    else:
        print(f"DIFFERENT: {len(got)} vs {len(want)} characters")
    return 1


if __name__ == "__main__":
    sys.exit(main())
