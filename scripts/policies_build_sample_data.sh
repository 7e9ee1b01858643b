#!/usr/bin/env bash
# Rebuild sample_data/policies/{hybrid,diffusion} and sample_data/observations/{nominal,val}
# (issue 4; the exact commands and seeds behind the shipped files, see sample_data/README.md).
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
HYBRID_STEPS=${HYBRID_STEPS:-4000}
DIFFUSION_STEPS=${DIFFUSION_STEPS:-4000}
N_NOM=${N_NOM:-250}
N_VAL=${N_VAL:-150}
STAGE=${STAGE:-all}
FACTORS="light_red light_green light_blue mat_red mat_green mat_blue trash_can_black trash_can_white laptop candle person table_height"

stage() { [[ "$STAGE" == all || "$STAGE" == "$1" ]]; }

if stage collect; then
  roboart sim collect --episodes "$TRAIN_EPISODES" --seed-offset 0 --out "$WORK/train" --workers "$WORKERS"
  roboart sim collect --episodes "$VAL_EPISODES" --seed-offset 100000 --out "$WORK/val" --workers "$WORKERS"
fi

if stage train; then
  roboart train --arch hybrid --data "$WORK/train" --out "$WORK/ckpt/hybrid" --steps "$HYBRID_STEPS" --seed 0 --resume
  roboart train --arch diffusion --data "$WORK/train" --out "$WORK/ckpt/diffusion" --steps "$DIFFUSION_STEPS" --seed 0 --resume
fi

if stage export; then
  for arch in hybrid diffusion; do
    python -c "from roboart.sim.train import export_checkpoint as e; e('$WORK/ckpt/$arch', 'sample_data/policies/$arch')"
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
  for arch in hybrid diffusion; do
    out="$WORK/rollouts/$arch"; mkdir -p "$out"
    roboart sim rollout --policy "sample_data/policies/$arch" --factor nominal --episodes "$NOMINAL_TRIALS" \
      --seed "$EVAL_SEED" --workers "$WORKERS" --out "$out/nominal.json" --quiet
    for f in $FACTORS; do
      roboart sim rollout --policy "sample_data/policies/$arch" --factor "$f" --episodes "$FACTOR_TRIALS" \
        --seed "$EVAL_SEED" --workers "$WORKERS" --out "$out/$f.json" --quiet
    done
    python -m roboart.sim.policies.truth --policy "$arch" --out "sample_data/policies/$arch/truth.json" "$out"/*.json
  done
fi
