#!/bin/bash
# Merges the N shards that shards.sbatch wrote into the report an unsharded run would
# write; submit.sh starts it once every shard has succeeded. The same environment as
# shards.sbatch (SHARDS, SHARD_DIR), plus
#   OUT        the report directory                default reports/<study name>
#SBATCH --job-name=hexrobust-merge
#SBATCH --time=00:30:00
#SBATCH --output=slurm-%j.out
#SBATCH --kill-on-invalid-dep=yes
set -euo pipefail
dirs=()
for ((k = 0; k < ${SHARDS:-16}; k++)); do
    dirs+=("${SHARD_DIR:-shards}/$k")
done
hexrobust merge "${dirs[@]}" ${OUT:+--out "$OUT"}
