#!/usr/bin/env bash
# Reproduces docs/model-card.md: generates the simulated data, trains EGA-Net-S and the two
# baselines the same way, measures every reported figure, and packages the EGA-Net-S weights.
# Every step resumes (generation skips finished scenes, training resumes its run folder,
# measurements skip files already written).  On the 2-core CPU machine: ≈ 25 min of
# generation, ≈ 95 min of training (two runs at a time, one thread each), ≈ 15 min of trials.
#
#   bash scripts/model-card.sh [WORK_DIR]      (default ./model-card-work; needs egagrasp[sim])
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
work=$(mkdir -p "${1:-model-card-work}" && cd "${1:-model-card-work}" && pwd)
samples=${EGAGRASP_SAMPLES:-$here/../shared/data}
cd "$work"
gen() { egagrasp sim generate --no-progress --json --workers 2 --objects "$@"; }

# 1. data: train objects only for training; test objects (ids ending in 0) for the OW test
gen train --out data/train/iso --scenes 500 --layout isolated --seed 1 > gen-iso.json
gen train --out data/train/iso2 --scenes 700 --layout isolated --seed 2 > gen-iso2.json
gen train --out data/train/clutter --scenes 150 --layout clutter --seed 3 > gen-clutter.json
gen train --out data/train/nonclutter --scenes 250 --layout nonclutter --seed 3 > gen-nc.json
gen test --out data/test-iso --scenes 100 --layout isolated --seed 2 > gen-test.json

# 2. training: identical data, split, loss, schedule for every model
common=(--dataset folder --root data/train --dataset-option depth=stereo --split ow --folds 10
        --fold 0 --val-fraction 0.1 --input-size 112 --augment --epochs 20 --batch-size 8
        --lr 1e-3 --scheduler cosine --seed 0 --workers 0 --no-progress --no-tensorboard
        --cache-dir cache --set loss_quality=5 --set loss_positive_weight=10)
train() {  # run-name model [options]
  local name=$1 model=$2; shift 2
  if [ -f "runs/$name/results.json" ]; then return; fi
  if [ -f "runs/$name/last.pt" ]; then
    OMP_NUM_THREADS=1 egagrasp train --resume "runs/$name" >> "train-$name.log" 2>&1
  else
    OMP_NUM_THREADS=1 egagrasp train "${common[@]}" --model "$model" "$@" --out "runs/$name" \
      > "train-$name.log" 2>&1
  fi
}
train eganet-s eganet --model-option base_channels=16 &
(train grconvnet-16 grconvnet --model-option channels=16 && train ggcnn2 ggcnn2) &
wait

# 3. measurements
mkdir -p card
runs=(eganet-s grconvnet-16 ggcnn2)
for run in "${runs[@]}"; do
  w=runs/$run/best.pt
  ev() { [ -s "card/$run-$1.json" ] || egagrasp evaluate --weights "$w" --json --cache-dir cache \
           "${@:2}" > "card/$run-$1.json"; }
  ev simtest --dataset folder --root data/test-iso --depth stereo
  ev cornell --dataset cornell --root "$samples/cornell"
  ev jacquard --dataset jacquard --root "$samples/jacquard"
done
for cond in isolated:opaque isolated:transparent isolated:specular nonclutter:opaque \
            clutter:opaque nonclutter:opaque,transparent,specular \
            clutter:opaque,transparent,specular; do
  layout=${cond%%:*} mat=${cond#*:}
  bench() {  # name, then the policy/weights arguments
    local f="card/sim-$1-$layout-$mat.json"; shift
    [ -s "$f" ] || OMP_NUM_THREADS=1 egagrasp sim benchmark "$@" --layout "$layout" \
      --materials "$mat" --trials 50 --seed 100 --json --no-progress > "$f"
  }
  for policy in random analytic oracle; do bench "$policy" --policy "$policy"; done
  for run in "${runs[@]}"; do bench "$run" --weights "runs/$run/best.pt"; done
done

# 4. the packaged default
python "$here/scripts/package_weights.py" runs/eganet-s --name eganet-s-sim
echo "done: figures in $work/card, weights in $here/src/egagrasp/weights"
