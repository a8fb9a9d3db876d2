#!/usr/bin/env bash
# Issue 22 ("EGA-Net earns its name"): a simulated dataset at Jacquard scale, as resumable
# background steps of at most ~2 h each on the project's 2-core CPU.  Every step skips what
# is done (sim generate resumes per scene), so rerunning a step after an interruption — or in
# a later session — continues where it stopped.  Logs and the per-step JSON summaries go to
# WORK/logs/.  Run it in the background:
#
#   nohup bash scripts/eganet-scale.sh WORK gen-iso-a > WORK/logs/nohup.out 2>&1 &
#   bash scripts/eganet-scale.sh WORK status          # what is done, per folder
#
# Steps (train objects unless named; all kinds: the blobs, boxes, cylinders, every everyday
# kind, the thin objects and pybullet_data's meshes; domain randomisation version 2; 48
# candidates per scene; VIEWS images per training scene, default 5 — Jacquard's own ratio of
# renders per object — each view its own camera, light, colours and sensor, the scene's
# verified grasps projected into every view that sees them):
#   gen-iso-a, gen-iso-b       isolated, 600 and 850 scenes (seeds 2231, 2241)
#   gen-nonclutter-a, -b       non-clutter, 4 objects, 200 and 150 scenes (seeds 2232, 2242)
#   gen-clutter-a, -b          clutter, 5 objects, 200 and 150 scenes (seeds 2233, 2243)
#   gen-val                    held-out scenes of train objects for choosing, one view each:
#                              200 isolated + 60 clutter (seeds 2291, 2292; never trained on)
#   gen-all                    gen-val, then the a steps, then the b steps (≈ 10,000 labelled
#                              training images)
#   train-NAME [IMAGES]        train configs/scale-NAME.yaml (eganet-s-rgbd, eganet-s-d,
#                              ggcnn2, grconvnet16) on WORK/data/train, or on a nested subset
#                              of IMAGES training images (the data-size curve: 741, 2500);
#                              one thread, resumable per epoch; run folder WORK/runs/NAME[-N]
#                              e.g.  bash scripts/eganet-scale.sh WORK "train-ggcnn2 741"
#   eval-RUN                   the run folder RUN's figures: the rectangle metric on val/iso and
#                              val/clutter, sim benchmark isolated and clutter on test objects
#                              (seed 4242, 50 trials, the dataset's materials and kinds) —
#                              what chooses — and scripts/measure_real.py on the shared real
#                              samples (reported, never used to choose); WORK/runs/RUN.eval.jsonl
#   link-a                     WORK/data/train-a: links to the a folders (iso-a, clutter-a,
#                              nonclutter-a, 4,726 images), the pool of the curve's 741- and
#                              2,500-image points: TRAIN_ROOT=WORK/data/train-a TAG=a
#   status                     scenes done / labelled images / grasps per folder
# Train on all of them with --root WORK/data/train (a folder of folders is one dataset).
# Proportions (by image): about 65 % isolated (Jacquard's and Cornell's look: one object),
# 17 % each non-clutter and clutter (the RealSense bin frames and the robot cell); a multi-object
# scene's image costs about twice an isolated one's.
# Materials: per object half opaque, a quarter glass, a quarter metal
# (MATERIALS=opaque,opaque,transparent,specular: the list is drawn from uniformly) — the
# paper's transparent and specular objects, as the glass/metal camera model renders them.
# Session 9–10's folders (iso-a v1, iso-b, clutter-a: one view per scene, 4,894 images) were
# on a machine that is gone; the steps above replace them.
# Environment: WORKERS (default 2), NICE (default 10: the machine stays usable), MATERIALS,
# VIEWS (default 5); for train steps TRAIN_ROOT (default WORK/data/train), BUDGET (training
# samples: epochs = BUDGET / IMAGES, the same optimiser steps at every point of the curve),
# EPOCHS, TAG (appended to the run folder's name), CROP_ANYWHERE (the share of training crops
# cut anywhere in the view instead of around a label: train --crop-anywhere; default the
# config's, 0 — give the run its own TAG, e.g. TAG=a-any), AMP (train --amp: bf16 = bfloat16
# autocast, 2.5× faster EGA-Net-S steps on a CPU with AVX512-BF16, docs/benchmarks.md) and
# CHANNELS_LAST (true/false: the channels-last memory format, train --set channels_last=…).
set -euo pipefail
cd "$(dirname "$0")/.."  # the repository: configs/ are read from here
WORK=$(realpath -m "${1:-runs/scale}"); shift || true
if [ $# -eq 0 ]; then set -- status; fi
STEPS=("$@")  # one argument a step: "train-ggcnn2 741" is one step
WORKERS=${WORKERS:-2}
NICE=${NICE:-10}
mkdir -p "$WORK/logs" "$WORK/data"
gen() {  # folder scenes layout objects seed [views]
  local out="$WORK/data/$1" views=${6:-${VIEWS:-5}}
  echo "$(date -Is) start $1: $2 $3 scenes, $4 objects, seed $5, $views views" \
    >> "$WORK/logs/steps.log"
  nice -n "$NICE" egagrasp sim generate --domain random --kinds all --out "$out" \
    --materials "${MATERIALS:-opaque,opaque,transparent,specular}" --views "$views" \
    --scenes "$2" --layout "$3" --objects "$4" --seed "$5" --workers "$WORKERS" \
    --no-progress --json >> "$WORK/logs/${1//\//-}.jsonl" 2>> "$WORK/logs/${1//\//-}.err"
  echo "$(date -Is) done $1" >> "$WORK/logs/steps.log"
}
train() {  # config name, [training images]; the epochs: EPOCHS, or BUDGET samples / images
  local name=$1 images=${2:-} run="$WORK/runs/$1${2:+-$2}${TAG:+-$TAG}" extra=()
  if [ -n "$images" ]; then extra=(--set "train_images=$images"); fi
  if [ -n "${CROP_ANYWHERE:-}" ]; then extra+=(--crop-anywhere "$CROP_ANYWHERE"); fi
  if [ -n "${AMP:-}" ]; then extra+=(--amp "$AMP"); fi
  if [ -n "${CHANNELS_LAST:-}" ]; then extra+=(--set "channels_last=$CHANNELS_LAST"); fi
  if [ -n "${EPOCHS:-}" ]; then extra+=(--epochs "$EPOCHS")
  elif [ -n "${BUDGET:-}" ] && [ -n "$images" ]; then
    extra+=(--epochs $(( (BUDGET + images / 2) / images )))
  fi
  mkdir -p "$WORK/runs"
  if [ -f "$run/results.json" ]; then return 0; fi
  echo "$(date -Is) start train $name ${images:-all}" >> "$WORK/logs/steps.log"
  if [ -f "$run/last.pt" ]; then
    OMP_NUM_THREADS=1 nice -n "$NICE" egagrasp train --resume "$run" --no-progress \
      >> "$run.log" 2>&1
  else
    OMP_NUM_THREADS=1 nice -n "$NICE" egagrasp train --config "configs/scale-$name.yaml" \
      --root "${TRAIN_ROOT:-$WORK/data/train}" --out "$run" --workers 1 --no-progress "${extra[@]}" \
      >> "$run.log" 2>&1
  fi
  echo "$(date -Is) done train $name ${images:-all}" >> "$WORK/logs/steps.log"
}
evaluate() {  # run folder name: the choice's figures (simulated only) + the real samples
  local run="$WORK/runs/$1" out="$WORK/runs/$1.eval.jsonl" w r
  w="$run/best.pt"; [ -f "$w" ] || w="$run/last.pt"
  [ -f "$out" ] && return 0
  if [ ! -f "$w" ]; then echo "eval $1: no $run/best.pt nor last.pt (did it train?)" >&2; return 1; fi
  echo "$(date -Is) start eval $1" >> "$WORK/logs/steps.log"
  rm -f "$out.tmp"
  for part in iso clutter; do  # held-out scenes of train objects, never trained on
    r=$(OMP_NUM_THREADS=2 egagrasp evaluate --dataset folder --root "$WORK/data/val/$part" \
        --depth stereo --split all --weights "$w" --json)
    echo "{\"run\": \"$1\", \"what\": \"val-$part\", \"result\": $r}" >> "$out.tmp"
  done
  for layout in isolated clutter; do  # test objects, seed 4242: chosen once, never tuned on
    r=$(OMP_NUM_THREADS=2 egagrasp sim benchmark --weights "$w" --layout "$layout" \
        --objects test --materials opaque,opaque,transparent,specular --kinds all \
        --trials "${TRIALS:-50}" --seed 4242 --no-progress --json)
    echo "{\"run\": \"$1\", \"what\": \"sim-$layout\", \"result\": $r}" >> "$out.tmp"
  done
  # the shared real samples: reported for every candidate, never used to choose
  OMP_NUM_THREADS=2 python scripts/measure_real.py "$w" --json "$run.real.json" \
    --samples "${EGAGRASP_SAMPLES:-$PWD/../shared/data}" > "$run.real.log" 2>&1 \
    || echo "eval $1: the real samples failed, see $run.real.log" >&2
  mv "$out.tmp" "$out"
  echo "$(date -Is) done eval $1" >> "$WORK/logs/steps.log"
}
for step in "${STEPS[@]}"; do
  case $step in
    eval-*) evaluate "${step#eval-}" ;;
    train-*\ *) name=${step%% *}; train "${name#train-}" "${step#* }" ;;
    train-*) train "${step#train-}" ;;
    gen-iso-a) gen train/iso-a 600 isolated train 2231 ;;
    gen-iso-b) gen train/iso-b 850 isolated train 2241 ;;
    gen-nonclutter-a) gen train/nonclutter-a 200 nonclutter train 2232 ;;
    gen-nonclutter-b) gen train/nonclutter-b 150 nonclutter train 2242 ;;
    gen-clutter-a) gen train/clutter-a 200 clutter train 2233 ;;
    gen-clutter-b) gen train/clutter-b 150 clutter train 2243 ;;
    gen-val)
      gen val/iso 200 isolated train 2291 1
      gen val/clutter 60 clutter train 2292 1
      ;;
    gen-all)
      bash "$PWD/scripts/eganet-scale.sh" "$WORK" gen-val gen-iso-a gen-clutter-a gen-nonclutter-a gen-iso-b gen-clutter-b \
        gen-nonclutter-b
      ;;
    link-a)
      mkdir -p "$WORK/data/train-a"
      for f in iso-a clutter-a nonclutter-a; do ln -sfn "../train/$f" "$WORK/data/train-a/$f"; done
      ;;
    status)
      for d in "$WORK"/data/*/*/; do
        [ -f "$d/generate.json" ] || continue
        [ -L "${d%/}" ] && continue  # train-a's links: counted where they point
        n=$(find "$d" -name '*_scene.json' | wc -l)
        l=$(find "$d" -name '*_grasps.txt' | wc -l)  # every view of a scene
        echo "$(basename "$(dirname "$d")")/$(basename "$d"): $n scenes, $l labelled images," \
             "$(du -sh "$d" | cut -f1)"
      done
      ;;
    *) echo "unknown step $step" >&2; exit 2 ;;
  esac
done
