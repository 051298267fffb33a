#!/usr/bin/env bash
# One shard of a sonotree campaign, as one task of a Slurm job array:
#   sbatch --array=1-N --export=ALL,SONOTREE_OUT=DIR,SONOTREE_SHARDS=N \
#          bench/slurm/campaign_shard.sbatch PROCEDURE --population FILE --runs R --seed S [--set k=v ...]
# Task I runs the patients with index % N == I-1 into $SONOTREE_OUT/shard-I,
# with as many runs at a time as the task has CPUs. A requeued task keeps the
# runs it finished (they are kept under runs/ and reused).
#SBATCH --job-name=sonotree-campaign
#SBATCH --cpus-per-task=1
set -euo pipefail
: "${SLURM_ARRAY_TASK_ID:?submit with sbatch --array=1-N}"
N=${SONOTREE_SHARDS:-${SLURM_ARRAY_TASK_COUNT:?set SONOTREE_SHARDS}}
OUT=${SONOTREE_OUT:-out/campaign}
BIN=${SONOTREE_BIN:-sonotree}
exec "$BIN" campaign "$@" --shard "$SLURM_ARRAY_TASK_ID/$N" --jobs "${SLURM_CPUS_PER_TASK:-1}" \
    --out "$OUT/shard-$SLURM_ARRAY_TASK_ID"
