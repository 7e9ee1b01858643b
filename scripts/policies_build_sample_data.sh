#!/usr/bin/env bash
# Rebuild sample_data/policies/{hybrid,diffusion} and sample_data/observations/{nominal,val}
# (the exact commands and seeds behind the shipped files, see sample_data/README.md).
#
#   scripts/policies_build_sample_data.sh                 # everything (hours on 2 cores)
#   STAGE=truth scripts/policies_build_sample_data.sh     # only one stage: collect|train|export|truth
#
# Larger sets on demand: N_NOM=1000 N_VAL=500 STAGE=export ... (the observation sets are subsets of
# the collected first frames; collect more with VAL_EPISODES=...).
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${WORK:-/tmp/roboart-sample}
WORKERS=${WORKERS:-1}
TRAIN_EPISODES=${TRAIN_EPISODES:-1200}   # seeds 0 .. 1199 (training demonstrations)
VAL_EPISODES=${VAL_EPISODES:-150}        # seeds 100000 .. 100149 (held out: S_val)
EVAL_SEED=${EVAL_SEED:-200000}           # rollout seeds (disjoint from both)
NOMINAL_TRIALS=${NOMINAL_TRIALS:-100}
FACTOR_TRIALS=${FACTOR_TRIALS:-50}
declare -A EXECUTE=([hybrid]=10 [diffusion]=10)  # actions executed per chunk before re-querying (appendix C: all 10)
N_NOM=${N_NOM:-1000}
N_VAL=${N_VAL:-150}
STAGE=${STAGE:-all}

stage() { [[ "$STAGE" == all || "$STAGE" == "$1" ]]; }

if stage collect; then
  roboart sim collect --episodes "$TRAIN_EPISODES" --seed-offset 0 --out "$WORK/train" --workers "$WORKERS"
  roboart sim collect --episodes "$VAL_EPISODES" --seed-offset 100000 --out "$WORK/val" --workers "$WORKERS"
fi

if stage train; then
  # The recipe behind the shipped checkpoints (each step is deterministic given the data):
  # phase 1 without Fourier features; the first 1000 steps ran while collection was still going
  # and saw only the first ~420 episodes (hence --max-episodes), then all 1200.
  declare -A FIRST=([hybrid]=419 [diffusion]=420) PHASE1_END=([hybrid]=4750 [diffusion]=5500)
  declare -A PHASE2_END=([hybrid]=7500 [diffusion]=6750)   # where phase 2 (constant rate) was stopped
  for arch in hybrid diffusion; do
    ck="$WORK/ckpt/$arch"
    roboart train --arch $arch --data "$WORK/train" --out "$ck" --steps 1000 --seed 0 --snapshot-every 500 \
      --fourier-freqs 0 --max-episodes "${FIRST[$arch]}" --resume
    roboart train --arch $arch --data "$WORK/train" --out "$ck" --steps "${PHASE1_END[$arch]}" --seed 0 \
      --snapshot-every 500 --fourier-freqs 0 --resume
    # phase 2: add zero-initialised Fourier keypoint/proprio features, fine-tune 6000 steps
    python -c "from roboart.sim.train import add_fourier_features as a; a('$ck', '$WORK/ckpt2/${arch}_init', 6)"
    roboart train --arch $arch --data "$WORK/train" --init "$WORK/ckpt2/${arch}_init" --out "$WORK/ckpt2/$arch" \
      --steps "${PHASE2_END[$arch]}" --seed 1 --snapshot-every 500 --resume
    # phase 3: from the phase-2 checkpoint, 4000 steps of cosine decay 3e-4 -> 1e-5 (the constant
    # rate had left the loss noisy; the decay halved it and lifted nominal success from 34% to ~70%)
    roboart train --arch $arch --data "$WORK/train" --init "$WORK/ckpt2/$arch" --out "$WORK/ckpt3/$arch" \
      --steps 4000 --lr 3e-4 --warmup 100 --schedule cosine --min-lr 1e-5 --seed 2 --snapshot-every 1000 --resume
  done
  # phase 4 (diffusion only; it trailed the hybrid policy): 6000 more steps of cosine decay 2e-4 -> 1e-5
  roboart train --arch diffusion --data "$WORK/train" --init "$WORK/ckpt3/diffusion" --out "$WORK/ckpt4/diffusion" \
    --steps 6000 --lr 2e-4 --warmup 100 --schedule cosine --min-lr 1e-5 --seed 3 --snapshot-every 2000 --resume
fi

if stage export; then
  declare -A FINAL=([hybrid]="$WORK/ckpt3/hybrid" [diffusion]="$WORK/ckpt4/diffusion")
  for arch in hybrid diffusion; do
    python -c "from roboart.sim.train import export_checkpoint as e; e('${FINAL[$arch]}', 'sample_data/policies/$arch', ${EXECUTE[$arch]})"
  done
  python - "$WORK" "$N_NOM" "$N_VAL" <<'PY'
import shutil, sys
from roboart.core.observations import ObservationSet
work, n_nom, n_val = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
for src, dst, n in ((f"{work}/train/observations", "sample_data/observations/nominal", n_nom),
                    (f"{work}/val/observations", "sample_data/observations/val", n_val)):
    obs = [o for o in ObservationSet(src) if o.metadata.get("success", True)][:n]  # successful demos only
    shutil.rmtree(dst, ignore_errors=True)
    ObservationSet.write(dst, obs)
    print(dst, len(obs))
PY
fi

if stage truth; then
  # roboart.sim.rollout.rollout (= `roboart sim rollout`) under nominal + the twelve factors, same
  # seeds; resumable (a factor whose result file exists is skipped)
  for arch in hybrid diffusion; do
    python -m roboart.sim.policies.truth --policy $arch --out "sample_data/policies/$arch/truth.json" \
      --measure "sample_data/policies/$arch" --results-dir "$WORK/rollouts/$arch" \
      --episodes "$FACTOR_TRIALS" --nominal-episodes "$NOMINAL_TRIALS" --seed "$EVAL_SEED" --workers "$WORKERS"
  done
fi
