#!/usr/bin/env bash
# Issue 23: the few-shot recipe on real Cornell frames, as docs/training.md ("Fine-tuning on
# real frames") measured it.  Builds WORK/c50 (links to the 10 images of shared/data/cornell
# and the 40 of cornell-dev, plus a z.txt naming each image's object, assigned by eye), then
# runs the object-wise 5-fold cross-validation of the default recipe, scoring each fold's own
# training frames, and the learning curve (5, 10, 25 training frames per fold).  Every run is
# resumable: rerun the same command.  ~16 min per full cross-validation on the 2-core CPU.
# With REPLAY (a folder of simulated frames of train objects, e.g. egagrasp sim generate
# --domain random --kinds all --objects train --scenes 200 --out REPLAY) also the 5- and
# 10-frame curve with replayed frames (--replay).
#   bash scripts/fewshot-cornell.sh WORK [SAMPLES] [REPLAY]
set -euo pipefail
WORK=$(realpath -m "${1:-runs/fewshot-cornell}")
SAMPLES=$(realpath "${2:-${EGAGRASP_SAMPLES:-../shared/data}}")
mkdir -p "$WORK/c50/01" "$WORK/logs"
ln -sf "$SAMPLES"/cornell/01/* "$SAMPLES"/cornell-dev/01/* "$WORK/c50/01/"
# image number → object (Cornell's z.txt layout: image, object id, name)
python - "$WORK/c50/z.txt" <<'PY'
import sys
objects = [(100, 105, "stapler"), (106, 109, "sunglasses_green"), (110, 113, "high_heel"),
           (114, 117, "sneaker"), (118, 121, "marker"), (122, 125, "mouse"),
           (126, 128, "tape"), (129, 132, "highlighter"), (133, 136, "sunglasses_yellow"),
           (137, 140, "small_box"), (141, 144, "popcorn_box"), (145, 148, "cereal_box"),
           (149, 149, "box_149")]
with open(sys.argv[1], "w") as f:
    for oid, (lo, hi, name) in enumerate(objects):
        for n in range(lo, hi + 1):
            f.write(f"{n} {oid} {name}\n")
PY
cv() {  # name [train options]
  local name=$1; shift
  OMP_NUM_THREADS=1 egagrasp train --init ggcnn2-dr --dataset cornell --root "$WORK/c50" \
    --split ow --cross-validate 5 --score-train --out "$WORK/cv/$name" --no-progress \
    --workers 0 "$@" > "$WORK/logs/$name.log" 2>&1
  tail -4 "$WORK/logs/$name.log"
}
cv default
for n in 5 10 25; do cv "frames-$n" --train-frames "$n"; done
if [ -n "${3:-}" ]; then
  for n in 5 10; do cv "frames-$n-replay" --train-frames "$n" --replay "$(realpath "$3")"; done
fi
