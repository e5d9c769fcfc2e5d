#!/bin/bash
# Submits shards.sbatch as an array of SHARDS tasks (one shard each), then merge.sbatch
# with --dependency=afterok on the array, so the merge runs once every shard has
# succeeded (and is cancelled if one fails). Run it from the directory the study and
# output paths are relative to, with hexrobust on PATH; the jobs see this environment
# (STUDY, SHARDS, INSTANCES, BACKEND, SHARD_DIR, OUT: see the two scripts), and
#   CPUS_PER_TASK  CPUs per shard                  default 8 (shards.sbatch)
# Prints the two job ids: ARRAY_JOB_ID MERGE_JOB_ID.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
export SHARDS="${SHARDS:-16}"
array="$(sbatch --parsable --array="0-$((SHARDS - 1))" \
    ${CPUS_PER_TASK:+--cpus-per-task="$CPUS_PER_TASK"} "$here/shards.sbatch")"
array="${array%%;*}" # --parsable prints ID or ID;CLUSTER
merge="$(sbatch --parsable --dependency="afterok:$array" "$here/merge.sbatch")"
echo "$array ${merge%%;*}"
