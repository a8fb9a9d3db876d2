#!/usr/bin/env bash
# One task of a scheduler's job array: generates shard INDEX of COUNT of one `sim generate`
# run, into OUT/shard-INDEX (resumable: a restarted task skips its finished scenes).
#
#   SLURM:       sbatch --array=0-49 --cpus-per-task=4 scripts/sim-array.sh OUT [generate options]
#                (SLURM_ARRAY_TASK_ID is the index, SLURM_ARRAY_TASK_COUNT the count)
#   Kubernetes:  an Indexed Job (completionMode: Indexed, completions: 50) whose container runs
#                scripts/sim-array.sh OUT …  with SHARDS=50 in its env
#                (JOB_COMPLETION_INDEX is the index)
#   by hand:     SHARD_INDEX=3 SHARDS=8 scripts/sim-array.sh OUT …
#
# Every task must get the same generate options (--scenes is the whole run's count, --seed the
# run's seed); `egagrasp sim manifest OUT/shard-* --out OUT/manifest.json` then checks that
# the shards belong together and joins them; train/evaluate take --root OUT/manifest.json.
# Options: WORKERS (default: the CPUs the scheduler gave, else nproc), EGAGRASP (the command).
set -euo pipefail
if [[ $# -lt 1 ]]; then
    echo "usage: $0 OUT [egagrasp sim generate options, e.g. --scenes 20000 --domain random]" >&2
    exit 2
fi
out=$1; shift
index=${SHARD_INDEX:-${SLURM_ARRAY_TASK_ID:-${JOB_COMPLETION_INDEX:-}}}
count=${SHARDS:-${SLURM_ARRAY_TASK_COUNT:-}}
if [[ -z "$index" || -z "$count" ]]; then
    echo "$0: no shard index/count: set by SLURM (SLURM_ARRAY_TASK_ID, SLURM_ARRAY_TASK_COUNT)," \
         "a Kubernetes Indexed Job (JOB_COMPLETION_INDEX, with SHARDS=N) or by hand" \
         "(SHARD_INDEX, SHARDS)" >&2
    exit 2
fi
if ! [[ "$index" =~ ^[0-9]+$ && "$count" =~ ^[0-9]+$ ]]; then
    echo "$0: shard index '$index' and count '$count' must be whole numbers" >&2
    exit 2
fi
# SLURM numbers array tasks from --array's first value: an array of 1-50 gives index 1..50
if [[ -n "${SLURM_ARRAY_TASK_MIN:-}" && -z "${SHARD_INDEX:-}" ]]; then
    index=$(( index - SLURM_ARRAY_TASK_MIN ))
fi
if (( index >= count )); then
    echo "$0: shard index $index of $count is not 0 <= index < count" >&2
    exit 2
fi
workers=${WORKERS:-${SLURM_CPUS_PER_TASK:-$(nproc)}}
mkdir -p "$out/shard-$index"
log="$out/shard-$index/generate.log"
echo "$(date -Is) shard $index/$count on $(hostname), $workers worker(s): $*" >> "$log"
${EGAGRASP:-egagrasp} sim generate --out "$out/shard-$index" --shard "$index/$count" \
    --workers "$workers" --no-progress "$@" 2>&1 | tee -a "$log"
