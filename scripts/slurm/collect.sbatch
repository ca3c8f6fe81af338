#!/bin/bash
# The results of a sharded twinfault run, once every shard is done: submit it with a dependency
# on the array job (scripts/slurm/submit.sh does both).
#
#   sbatch --dependency=afterok:ARRAY_JOB scripts/slurm/collect.sbatch CONFIG RUNS_DIR RESULTS_DIR
#SBATCH --job-name=twinfault-collect
#SBATCH --cpus-per-task=2
#SBATCH --output=slurm-%j-collect.out
set -euo pipefail
config=${1:?usage: sbatch collect.sbatch CONFIG RUNS_DIR RESULTS_DIR [--set KEY=VALUE ...]}
runs=${2:?the shared runs folder}
results=${3:?where NAME/ results go}
shift 3
exec "${TWINFAULT:-target/release/twinfault}" --threads "${SLURM_CPUS_PER_TASK:-1}" \
    --log-format json collect "$config" --runs-dir "$runs" --results-dir "$results" "$@"
