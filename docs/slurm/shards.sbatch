#!/bin/bash
# One shard of a hexrobust study per array task (submit.sh submits the array and the
# merge). Settings come from the environment, which sbatch passes on to the job:
#   STUDY      the study file                      default studies/robustness.toml
#   SHARDS     N, the shard count (the array size) default 16
#   INSTANCES  instances over all N shards         default 1000000
#   BACKEND    auto, gpu or cpu                    default auto
#   SHARD_DIR  task K writes SHARD_DIR/K           default shards
# Relative paths are relative to the directory sbatch was run from.
#SBATCH --job-name=hexrobust-shard
#SBATCH --array=0-15
#SBATCH --cpus-per-task=8
#SBATCH --time=01:00:00
#SBATCH --output=slurm-%A_%a.out
set -euo pipefail
SHARDS="${SHARDS:-16}"
if [ "$SLURM_ARRAY_TASK_COUNT" != "$SHARDS" ]; then
    echo "the array has $SLURM_ARRAY_TASK_COUNT tasks but SHARDS=$SHARDS" >&2
    exit 1
fi
# the CPU backend's threads: the CPUs Slurm gave this task
export RAYON_NUM_THREADS="${SLURM_CPUS_PER_TASK:-0}"
hexrobust run "${STUDY:-studies/robustness.toml}" \
    --instances "${INSTANCES:-1000000}" --backend "${BACKEND:-auto}" \
    --shard "$SLURM_ARRAY_TASK_ID/$SHARDS" --out "${SHARD_DIR:-shards}/$SLURM_ARRAY_TASK_ID"
