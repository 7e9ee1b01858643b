"""Policy rollouts: cameras rendered only when an observation is used vs at every control step.

The cell's episode loop (``roboart.sim.rollout``) renders the two cameras only when the controller
is queried (or a demonstration is recorded). The peer is the eager loop it replaced: both cameras
rendered after every 10 Hz step, which is what a gym-style ``env.step`` returning an observation
does. Same policy, factor and seeds in one process, one thread; the outcomes must be identical
(rendering does not touch physics), only the wall clock differs.

    python benchmarks/bench_policy_rollout.py [--policy sample_data/policies/hybrid] [--episodes 8]
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(policy: str, factor: str, seeds: range, eager: bool) -> tuple[float, list[tuple[bool, int, int]]]:
    import torch

    from roboart.sim.config import CellConfig
    from roboart.sim.policies import load_policy
    from roboart.sim.rollout import run_episode
    from roboart.sim.scene import Cell

    torch.set_num_threads(1)
    ctl = load_policy(policy)
    cell = Cell(CellConfig())
    if eager:  # the peer: every step renders both cameras, whether or not anyone looks
        step = cell.step

        def eager_step(action, render: bool = True):
            obs = step(action, render=True)
            return obs if render else None

        cell.step = eager_step
    try:
        t0 = time.perf_counter()
        out = [(r.success, r.steps, r.queries) for r in (run_episode(ctl, factor, s, cell=cell) for s in seeds)]
        return time.perf_counter() - t0, out
    finally:
        cell.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default=str(ROOT / "sample_data" / "policies" / "hybrid"))
    ap.add_argument("--factor", default="nominal")
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--seed", type=int, default=300000)
    args = ap.parse_args()
    seeds = range(args.seed, args.seed + args.episodes)
    lazy_s, lazy = run(args.policy, args.factor, seeds, eager=False)
    eager_s, eager = run(args.policy, args.factor, seeds, eager=True)
    assert lazy == eager, "rendering changed an episode's outcome"
    steps = sum(s for _, s, _ in lazy)
    print(f"policy {args.policy} ({args.factor}, {args.episodes} episodes, {steps} control steps, "
          f"{sum(ok for ok, _, _ in lazy)} successes; load average {os.getloadavg()[0]:.2f})")
    print(f"  render when used (ours): {lazy_s:6.1f} s   {steps / lazy_s:6.1f} steps/s")
    print(f"  render every step (peer): {eager_s:6.1f} s   {steps / eager_s:6.1f} steps/s")
    print(f"  ratio (peer / ours): {eager_s / lazy_s:.2f}x")


if __name__ == "__main__":
    main()
