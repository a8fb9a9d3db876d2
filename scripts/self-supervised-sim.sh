#!/usr/bin/env bash
# The robot labels its own grasps, end to end in simulation (issue 14; docs/training.md):
#   1. collect: `egagrasp run --camera sim --robot sim` on everyday objects the packaged
#      default was never trained on (their test split), saving every attempt;
#   2. convert: `egagrasp data from-runs` (successes → labels, failures → negative evidence);
#   3. train:   `egagrasp train --init ggcnn2-dr` on those frames (partial labels; the settings
#               of docs/training.md's "after one round": lr 3e-4, 20 epochs, encoder frozen 10);
#   4. measure: the success rate on held-out scenes of the same objects (another seed, a
#      fresh scene per attempt), before (ggcnn2-dr) and after (the fine-tuned weights).
# Every step skips what is done, so rerunning continues.  Usage:
#   bash scripts/self-supervised-sim.sh [WORKDIR] [COLLECT_ATTEMPTS] [TEST_ATTEMPTS]
# Environment: KINDS (object kinds, default everyday), TILT (camera tilt °, default 0),
#   EXPLORE (the collection's --explore probability, default 0), DISTANCE (the camera's
#   distance from the table centre, m, default 0.8), ROUNDS (default 1; round k ≥ 2 collects
#   COLLECT_ATTEMPTS more with round k−1's model, seed 100+k−1, and trains from ggcnn2-dr on
#   every round's attempts: WORK/r<k>-collect, -frames, -train, -test).
#   KINDS=bowl,mug TILT=30 EXPLORE=0.3 bash scripts/self-supervised-sim.sh WORK 600 200
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=$(realpath -m "${1:-runs/self-supervised}")
N=${2:-300}
T=${3:-200}
KINDS=${KINDS:-everyday}
TILT=${TILT:-0}
EXPLORE=${EXPLORE:-0}
DISTANCE=${DISTANCE:-0.8}
SIM=(--camera sim --robot sim --sim-kinds "$KINDS" --sim-tilt "$TILT" --sim-distance "$DISTANCE"
     --sim-layout nonclutter
     --sim-fresh-scenes)
mkdir -p "$WORK"
if [ ! -f "$WORK/collect/summary.json" ]; then
  rm -rf "$WORK/collect"
  egagrasp run "${SIM[@]}" --seed 100 --attempts "$N" --explore "$EXPLORE" --run-dir "$WORK/collect" \
    > "$WORK/collect.log" 2>&1
fi
if [ ! -f "$WORK/frames/camera.json" ]; then
  egagrasp data from-runs "$WORK/collect" --out "$WORK/frames" > "$WORK/convert.log" 2>&1
fi
train_on() {  # FRAMES OUT: fine-tune ggcnn2-dr on FRAMES (resumes an interrupted run)
  if [ ! -f "$2/results.json" ]; then
    if [ -f "$2/last.pt" ]; then
      egagrasp train --resume "$2" --no-progress >> "$2.log" 2>&1
    else
      egagrasp train --dataset folder --root "$1" --init ggcnn2-dr --folds 1 \
        --epochs 20 --lr 3e-4 --freeze-encoder-epochs 10 --out "$2" --no-progress \
        --no-tensorboard >> "$2.log" 2>&1
    fi
  fi
}
test_on() {  # WEIGHTS DIR: T attempts on the held-out scenes (seed 200)
  if [ ! -f "$2/summary.json" ]; then
    rm -rf "$2"
    egagrasp run "${SIM[@]}" --seed 200 --attempts "$T" --weights "$1" \
      --run-dir "$2" --no-save-frames > "$2.log" 2>&1
  fi
}
train_on "$WORK/frames" "$WORK/train"
for w in before after; do
  weights=ggcnn2-dr; [ $w = after ] && weights="$WORK/train/best.pt"
  test_on "$weights" "$WORK/test-$w"
  python - "$WORK/test-$w/summary.json" "$w" <<'PY'
import json, sys
from egagrasp.grasp.metric import accuracy_text
s = json.load(open(sys.argv[1])); o = s["outcomes"]
print(f"{sys.argv[2]:>6}: success {accuracy_text(o['success'], s['attempts'])} of all attempts "
      f"(no grasp found {o['no_grasp']})")
PY
done
python scripts/paired.py "$WORK/test-before" "$WORK/test-after"
ROUNDS=${ROUNDS:-1}
prev="$WORK/train/best.pt"; runs=("$WORK/collect")
for ((k = 2; k <= ROUNDS; k++)); do
  R="$WORK/r$k"
  if [ ! -f "$R-collect/summary.json" ]; then
    rm -rf "$R-collect"
    egagrasp run "${SIM[@]}" --seed $((100 + k - 1)) --attempts "$N" --explore "$EXPLORE" \
      --weights "$prev" --run-dir "$R-collect" > "$R-collect.log" 2>&1
  fi
  runs+=("$R-collect")
  [ -f "$R-frames/camera.json" ] || egagrasp data from-runs "${runs[@]}" --out "$R-frames" \
    > "$R-convert.log" 2>&1
  train_on "$R-frames" "$R-train"
  test_on "$R-train/best.pt" "$R-test"
  echo "round $k ($(python -c "import json,sys; print(json.load(open(sys.argv[1]))['outcomes']['success'])" "$R-collect/summary.json") successes while collecting):"
  python scripts/paired.py "$WORK/test-before" "$R-test"
  prev="$R-train/best.pt"
done
