#!/bin/bash
# One shard of a twinfault run, as one task of a Slurm array job. Submit the array as
# 0..N-1 (N shards) with the configuration, the shared runs folder and any `--set` overrides:
#
#   sbatch --array=0-3 scripts/slurm/shard.sbatch experiments/seed_study.toml /shared/runs
#
# Every task must see the same runs folder (a shared filesystem); stage locks make tasks that
# need the same stage compute it once. TWINFAULT names the binary (default: the repository's
# target/release/twinfault, built once with the portable target in .cargo/config.toml).
#SBATCH --job-name=twinfault-shard
#SBATCH --cpus-per-task=2
#SBATCH --output=slurm-%A_%a.out
set -euo pipefail
config=${1:?usage: sbatch --array=0-(N-1) shard.sbatch CONFIG RUNS_DIR [--set KEY=VALUE ...]}
runs=${2:?the shared runs folder}
shift 2
if [[ -z "${SLURM_ARRAY_TASK_ID:-}" || "${SLURM_ARRAY_TASK_MIN:-}" != 0 ]]; then
    echo "shard.sbatch: submit it as an array job numbered from 0 (sbatch --array=0-N-1)" >&2
    exit 2
fi
count=$((SLURM_ARRAY_TASK_MAX + 1))
exec "${TWINFAULT:-target/release/twinfault}" --threads "${SLURM_CPUS_PER_TASK:-1}" \
    --log-format json run "$config" --shard "$SLURM_ARRAY_TASK_ID/$count" \
    --runs-dir "$runs" "$@"
