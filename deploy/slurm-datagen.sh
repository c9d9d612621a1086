#!/usr/bin/env bash
# Render a SPADE dataset as a Slurm job array: one shard per array task, then merge.
#   sbatch --array=0-15 deploy/slurm-datagen.sh /shared/spade-data
# After the array completes:
#   spade-datagen merge /shared/spade-data
#SBATCH --job-name=spade-datagen
#SBATCH --cpus-per-task=4
#SBATCH --mem=8G
#SBATCH --time=04:00:00
#SBATCH --output=spade-datagen-%A_%a.log
set -euo pipefail
OUT="${1:?usage: sbatch --array=0-(N-1) $0 OUT_DIR}"
# spade-datagen takes the shard index from SLURM_ARRAY_TASK_ID when --shard gives only the count.
exec spade-datagen render --out "$OUT" --shard "${SLURM_ARRAY_TASK_COUNT}" \
  --sequences "${SPADE_SEQUENCES:-250}" --frames "${SPADE_FRAMES:-60}" --res "${SPADE_RES:-512}" \
  --samples "${SPADE_SAMPLES:-16}" --seed "${SPADE_SEED:-0}" --flow
