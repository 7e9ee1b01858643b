"""``roboart embed`` and ``roboart train``: the sample policies (``roboart.sim.policies``).

    roboart embed --policy CKPT --observations DIR --out emb.npy [--batch-size 64]
    roboart train --arch hybrid|diffusion --data DIR [--data2 DIR2 --mix 0.2] --out CKPT
                  [--steps N --batch-size B --lr LR --schedule cosine --seed S --resume --init CKPT]

Both need the sim extra (torch + the policy code); imports happen inside the handlers.
"""
from __future__ import annotations

import argparse

from roboart.core.commandline import COMMON


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("embed", parents=[COMMON], help="embed observations with a sample policy checkpoint",
                       description="Write the policy's red-teaming embedding of every observation, "
                                   "(N, D) float32, rows in the set's order.")
    p.add_argument("--policy", required=True, help="policy checkpoint directory (roboart train --out)")
    p.add_argument("--observations", required=True, help="ObservationSet directory")
    p.add_argument("--out", required=True, help="output .npy file")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--device", default="cpu")
    p.set_defaults(func=run_embed)

    t = sub.add_parser("train", parents=[COMMON], help="train a sample policy on sim-cell demonstrations",
                       description="Train the hybrid or diffusion sample policy (paper appendix C, scaled "
                                   "down) on `roboart sim collect` demonstrations; seeded and resumable.")
    t.add_argument("--arch", required=True, choices=["hybrid", "diffusion"])
    t.add_argument("--data", required=True, help="a `roboart sim collect` directory")
    t.add_argument("--data2", default=None, help="second dataset for co-fine-tuning")
    t.add_argument("--mix", type=float, default=0.0, help="fraction of each batch drawn from --data2")
    t.add_argument("--init", default=None, help="start from this checkpoint (fine-tuning)")
    t.add_argument("--out", required=True, help="checkpoint directory")
    t.add_argument("--steps", type=int, default=3000, help="total optimisation steps")
    t.add_argument("--batch-size", type=int, default=32)
    t.add_argument("--lr", type=float, default=5e-4)
    t.add_argument("--weight-decay", type=float, default=1e-4)
    t.add_argument("--warmup", type=int, default=200)
    t.add_argument("--schedule", choices=["constant", "cosine"], default="constant",
                   help="learning rate after warm-up: constant, or cosine decay to --min-lr")
    t.add_argument("--min-lr", type=float, default=1e-5, help="final learning rate of the cosine schedule")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    t.add_argument("--checkpoint-every", type=int, default=250)
    t.add_argument("--snapshot-every", type=int, default=1000)
    t.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    t.add_argument("--max-episodes", type=int, default=None, help="use only the first N successful episodes")
    t.add_argument("--fourier-freqs", type=int, default=6,
                   help="Fourier frequencies on the keypoint/proprio tokens of a new model (0 = off)")
    t.set_defaults(func=run_train)


def run_embed(args: argparse.Namespace) -> int:
    from pathlib import Path

    import numpy as np

    from roboart.core.errors import RoboartError
    from roboart.core.observations import ObservationSet
    from roboart.core.progress import progress
    from roboart.sim.policies import PolicyCheckpointEmbedder

    if args.batch_size < 1:
        raise RoboartError("--batch-size must be >= 1")
    obs = ObservationSet(args.observations)
    emb = PolicyCheckpointEmbedder(args.policy, device=args.device, batch_size=args.batch_size)
    total = (len(obs) + args.batch_size - 1) // args.batch_size
    rows = [emb.embed(b) for b in progress(obs.batches(args.batch_size), desc="embed", total=total, quiet=args.quiet)]
    out = np.concatenate(rows).astype(np.float32)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    np.save(args.out, out, allow_pickle=False)
    if not args.quiet:
        print(f"{args.out}: {out.shape[0]} x {out.shape[1]} ({emb.arch} policy)")
    return 0


def run_train(args: argparse.Namespace) -> int:
    from roboart.sim.train import TrainConfig, train

    cfg = TrainConfig(arch=args.arch, data=args.data, out=args.out, data2=args.data2, mix=args.mix, init=args.init,
                      steps=args.steps, batch_size=args.batch_size, lr=args.lr, weight_decay=args.weight_decay,
                      warmup=args.warmup, schedule=args.schedule, min_lr=args.min_lr, seed=args.seed, resume=args.resume,
                      checkpoint_every=args.checkpoint_every, snapshot_every=args.snapshot_every,
                      threads=args.threads, max_episodes=args.max_episodes,
                      fourier_freqs=args.fourier_freqs, quiet=args.quiet)
    out = train(cfg)
    if not args.quiet:
        print(f"{out}: checkpoint written")
    return 0
