#!/bin/bash
# Submits a twinfault run as N array tasks plus a collect job that starts when all succeed, and
# prints the two job ids. Run it from the repository root (or set TWINFAULT).
#
#   scripts/slurm/submit.sh CONFIG N RUNS_DIR RESULTS_DIR [--set KEY=VALUE ...]
#
# Extra sbatch options (partition, time, account) go in SBATCH_* variables, e.g.
# SBATCH_PARTITION=short SBATCH_TIMELIMIT=02:00:00 scripts/slurm/submit.sh ...
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
config=${1:?usage: submit.sh CONFIG N RUNS_DIR RESULTS_DIR [--set KEY=VALUE ...]}
n=${2:?number of shards}
runs=${3:?the shared runs folder}
results=${4:?where NAME/ results go}
shift 4
if ! [[ "$n" =~ ^[1-9][0-9]*$ ]]; then
    echo "submit.sh: N = '$n': expected a positive number of shards" >&2
    exit 2
fi
array=$(sbatch --parsable --array="0-$((n - 1))" "$here/shard.sbatch" "$config" "$runs" "$@")
array=${array%%;*}
collect=$(sbatch --parsable --dependency="afterok:$array" "$here/collect.sbatch" \
    "$config" "$runs" "$results" "$@")
collect=${collect%%;*}
echo "array job $array ($n shards), collect job $collect"
