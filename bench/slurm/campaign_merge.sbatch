#!/usr/bin/env bash
# The merge of a campaign's shards, submitted after the array:
#   sbatch --dependency=afterok:ARRAY_JOB_ID --export=ALL,SONOTREE_OUT=DIR,SONOTREE_SHARDS=N \
#          bench/slurm/campaign_merge.sbatch
# Writes $SONOTREE_OUT/merged/campaign.json and campaign.md, the same as one whole run's.
#SBATCH --job-name=sonotree-merge
#SBATCH --cpus-per-task=1
set -euo pipefail
N=${SONOTREE_SHARDS:?set SONOTREE_SHARDS}
OUT=${SONOTREE_OUT:-out/campaign}
BIN=${SONOTREE_BIN:-sonotree}
dirs=()
for i in $(seq 1 "$N"); do dirs+=("$OUT/shard-$i"); done
exec "$BIN" campaign merge "${dirs[@]}" --out "$OUT/merged"
