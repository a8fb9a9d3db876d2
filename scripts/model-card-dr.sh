#!/usr/bin/env bash
# The recipe of the camera-aware default model (issue 11), as resumable steps.
# Every step skips what is done (sim generate resumes per scene, train --resume per epoch, a
# finished run is left alone), so rerunning this script after an interruption continues where
# it stopped.  Each step takes ≤ ~2 h on the project's 2-core CPU.
# Usage: bash scripts/model-card-dr.sh [WORKDIR] [STEP...]
#   steps: generate (train objects), generate-everyday (the everyday objects' train split,
#   for ggcnn2-dr-ev), generate-test (test objects), train (the two depth-only
#   EGA-Net-S candidates side by side), train-rgbd (the RGB-D candidate with colour dropout),
#   train-baselines (GG-CNN2, GR-ConvNet-16, the same way as the shipped one), or the name
#   of one config in configs/ to train just that run
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=$(realpath -m "${1:-runs/dr}"); shift || true
STEPS=${*:-generate generate-test train train-baselines train-rgbd}
mkdir -p "$WORK/runs"
gen() {  # out scenes layout objects seed
  egagrasp sim generate --domain random --out "$WORK/data/$1" --scenes "$2" --layout "$3" \
    --objects "$4" --seed "$5" --workers 2 --no-progress --json >> "$WORK/generate.log" 2>&1
}
train_one() {  # config name (configs/NAME.yaml); one thread, one data worker
  local run="$WORK/runs/$1"
  if [ -f "$run/results.json" ]; then return 0; fi
  if [ -f "$run/last.pt" ]; then
    OMP_NUM_THREADS=1 egagrasp train --resume "$run" --no-progress >> "$run.log" 2>&1
  else
    OMP_NUM_THREADS=1 egagrasp train --config "configs/$1.yaml" --root "$WORK/data/train" \
      --out "$run" --workers 1 --no-progress >> "$run.log" 2>&1
  fi
}
for step in $STEPS; do
  case $step in
    generate)
      gen train/iso 700 isolated train 11
      gen train/clutter 150 clutter train 12
      gen train/nonclutter 100 nonclutter train 13
      ;;
    generate-everyday)  # the everyday objects (bottles, mugs, fruit, tools…), train split
      egagrasp sim generate --domain random --kinds everyday --objects train --layout isolated \
        --scenes 200 --seed 21 --out "$WORK/data/train/everyday-iso" --workers 2 --no-progress \
        --json >> "$WORK/generate.log" 2>&1
      egagrasp sim generate --domain random --kinds everyday --objects train --layout clutter \
        --scenes 50 --seed 22 --out "$WORK/data/train/everyday-clutter" --workers 2 \
        --no-progress --json >> "$WORK/generate.log" 2>&1
      ;;
    generate-test)  # the simulated object-wise test set (test objects only)
      gen test-iso 100 isolated test 14
      ;;
    train)
      train_one eganet-s-dr-d & train_one eganet-s-dr-dl & wait
      ;;
    train-rgbd)
      train_one eganet-s-dr-rgbd
      ;;
    train-baselines)
      train_one ggcnn2-dr-dl & train_one grconvnet16-dr-dl & wait
      ;;
    *)  # a config's name trains just that one (e.g. grconvnet16-dr-dl)
      if [ -f "configs/$step.yaml" ]; then train_one "$step"
      else echo "unknown step $step (and no configs/$step.yaml)" >&2; exit 2; fi
      ;;
  esac
done
