#!/usr/bin/env bash
# Few-shot fine-tuning measured in simulation (issue 14; docs/training.md): a "lab camera"
# (the simulated one, tilted 30°) looking at everyday objects the packaged default was never
# trained on (their test split).  Labelled frames come from `sim generate` (every label a
# simulated successful grasp); the first 10 / 30 scenes fine-tune, the last 40 are held out.
#   rectangle accuracy on the held-out frames: ggcnn2-dr vs the 10- and 30-frame fine-tunes
#   (and the wall time of each fine-tune), then the grasp success rate in the simulated cell
#   (same camera, fresh scenes of the same objects, another seed) before and after.
# Every step skips what is done.  Usage: bash scripts/fewshot-sim.sh [WORKDIR] [TRIALS]
#   MATERIALS=transparent,specular SEED=500 bash scripts/fewshot-sim.sh WORK  (glass and metal)
#   KINDS=bowl,mug SEED=900 bash scripts/fewshot-sim.sh WORK  (only bowls and mugs)
#   CANDIDATES=480 ...  (denser labels: 480 simulated candidate grasps per scene, not 48)
#   TILT=75 ...  (a camera tilted 75° from vertical, beyond the default's 0–60° training range)
#   DISTANCE=1.5 ...  (the camera 1.5 m from the table centre, beyond the default's 0.3–1 m)
#   N_OBJECTS=1 ...  (objects per scene; default the non-clutter layout's 4)
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=$(realpath -m "${1:-runs/fewshot-sim}")
T=${2:-150}
MATERIALS=${MATERIALS:-opaque}
KINDS=${KINDS:-everyday}
SEED=${SEED:-300}
CANDIDATES=${CANDIDATES:-48}
TILT=${TILT:-30}
DISTANCE=${DISTANCE:-0.8}
N_OBJECTS=${N_OBJECTS:-}
mkdir -p "$WORK"
egagrasp sim generate --out "$WORK/all" --scenes 80 --layout nonclutter --objects test \
  --kinds "$KINDS" --materials "$MATERIALS" --seed "$SEED" --candidates "$CANDIDATES" --tilt "$TILT" --distance "$DISTANCE" ${N_OBJECTS:+--n-objects "$N_OBJECTS"} --workers 2 --no-progress --json > "$WORK/gen.log" 2>&1
split() {  # name first last
  if [ ! -d "$WORK/$1" ]; then
    mkdir -p "$WORK/$1.tmp"
    for d in $(ls -d "$WORK"/all/nonclutter_* | sed -n "$2,$3p"); do cp -r "$d" "$WORK/$1.tmp/"; done
    mv "$WORK/$1.tmp" "$WORK/$1"
  fi
}
split train10 1 10; split train30 1 30; split test 41 80
ev() {  # weights name
  [ -f "$WORK/items-$2.json" ] || egagrasp evaluate --dataset folder --root "$WORK/test" \
    --depth stereo --weights "$1" --save "$WORK/items-$2.json" --json > "$WORK/eval-$2.json"
  python -c "import json,sys; d=json.load(open(sys.argv[1])); print(sys.argv[2], d['correct'], '/', d['total'])" \
    "$WORK/eval-$2.json" "$2"
}
ev ggcnn2-dr default
for n in 10 30; do
  if [ ! -f "$WORK/ft$n/results.json" ]; then
    start=$(date +%s)
    egagrasp train --dataset folder --root "$WORK/train$n" --dataset-option depth=stereo \
      --init ggcnn2-dr --folds 1 --out "$WORK/ft$n" --no-progress --no-tensorboard \
      > "$WORK/ft$n.log" 2>&1
    echo "$(( $(date +%s) - start ))" > "$WORK/ft$n.seconds"
  fi
  echo "fine-tune on $n frames: $(cat "$WORK/ft$n.seconds") s wall"
  ev "$WORK/ft$n/best.pt" ft$n
  python scripts/paired.py "$WORK/items-default.json" "$WORK/items-ft$n.json"
done
SIM=(--camera sim --robot sim --sim-kinds "$KINDS" --sim-layout nonclutter --sim-tilt "$TILT" --sim-distance "$DISTANCE"
     ${N_OBJECTS:+--sim-n-objects "$N_OBJECTS"}
     --sim-materials "$MATERIALS"
     --sim-fresh-scenes --seed 400 --attempts "$T" --no-save-frames)
for w in default ft10; do
  weights=ggcnn2-dr; [ $w = ft10 ] && weights="$WORK/ft10/best.pt"
  [ -f "$WORK/sim-$w/summary.json" ] || { rm -rf "$WORK/sim-$w"; egagrasp run "${SIM[@]}" \
    --weights "$weights" --run-dir "$WORK/sim-$w" > "$WORK/sim-$w.log" 2>&1; }
  python -c "import json,sys; s=json.load(open(sys.argv[1])); print(sys.argv[2], 'sim success', s['outcomes']['success'], '/', s['attempts'])" \
    "$WORK/sim-$w/summary.json" "$w"
done
python scripts/paired.py "$WORK/sim-default" "$WORK/sim-ft10"
