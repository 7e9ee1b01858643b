"""Sim cell throughput: scripted rollouts with both cameras rendered at every control step.

Measures episodes per minute of ``roboart.sim.rollout("scripted", ...)`` (the same loop a policy
rollout runs: reset, render overhead + wrist each 10 Hz step, physics, IK) at the default 96x96
resolution with 1 and 2 worker processes, and prints ratios against the named peers: the
target of 60 episodes/min, and the single-worker run (parallel speed-up). Wall clock includes
spawning the workers. Other processes on the machine compete for the CPU: note the load average.

    python benchmarks/bench_sim.py [--episodes 60] [--factor nominal] [--resolution 96]
"""
from __future__ import annotations

import argparse
import os
import time

TARGET_PER_MIN = 60.0  # >= 60 episodes per minute on this 2-core machine


def measure(episodes: int, workers: int, factor: str, resolution: int, shadows: bool) -> tuple[float, dict]:
    from roboart.sim import CellConfig, rollout

    t0 = time.perf_counter()
    res = rollout("scripted", factor, episodes, seed=1000, workers=workers,
                  config=CellConfig(resolution=resolution, shadows=shadows))
    return time.perf_counter() - t0, res


def breakdown(resolution: int, shadows: bool, n: int = 20) -> dict[str, float]:
    """Milliseconds per reset, per control step without rendering, per two-camera observation."""
    from roboart.sim import Cell, CellConfig

    with Cell(CellConfig(resolution=resolution, shadows=shadows)) as cell:
        t0 = time.perf_counter()
        for s in range(n):
            cell.reset("nominal", s, render=False)
        reset = (time.perf_counter() - t0) / n
        t0 = time.perf_counter()
        for _ in range(n):
            cell.step([0.005, 0.0, -0.005, 0.0, 1.0], render=False)
        step = (time.perf_counter() - t0) / n
        t0 = time.perf_counter()
        for _ in range(n):
            cell.observe()
        obs = (time.perf_counter() - t0) / n
    return {"reset": reset * 1e3, "step": step * 1e3, "observe": obs * 1e3}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=60)
    ap.add_argument("--factor", default="nominal")
    ap.add_argument("--resolution", type=int, default=96)
    ap.add_argument("--shadows", action="store_true")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args()
    print(f"cpus={os.cpu_count()} load_avg={os.getloadavg()[0]:.2f} resolution={args.resolution} "
          f"shadows={args.shadows} factor={args.factor} episodes={args.episodes}")
    b = breakdown(args.resolution, args.shadows)
    print(f"one process: reset {b['reset']:.1f} ms, step (IK + 24 physics sub-steps) {b['step']:.1f} ms, "
          f"observation (overhead + wrist render) {b['observe']:.1f} ms")
    base = None
    for w in args.workers:
        secs, res = measure(args.episodes, w, args.factor, args.resolution, args.shadows)
        per_min = args.episodes / secs * 60
        steps = sum(res["steps"])
        base = base or per_min
        print(f"workers={w}: {per_min:7.1f} episodes/min ({secs:.1f} s, {steps / secs:.0f} steps/s, "
              f"success {res['successes']}/{res['episodes']})  "
              f"vs target {TARGET_PER_MIN:.0f}/min: x{per_min / TARGET_PER_MIN:.2f}  vs workers=1: x{per_min / base:.2f}")
    print(f"load_avg after={os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
