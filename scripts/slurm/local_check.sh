#!/bin/bash
# The cluster path, tested on one machine: installs Debian's Slurm and MUNGE packages, starts a
# single-node cluster on localhost (slurmctld + slurmd, both as root, with their state under
# WORK), submits a sweep as an array job of N shards with a dependent collect job
# (scripts/slurm/submit.sh), waits for both, runs the same sweep in one process, and compares:
# predictions, traces, resolved configuration and every point's bank (its selection rows) must
# be byte for byte the same, and metrics.json the same but for timings. Stops the daemons.
#
#   scripts/slurm/local_check.sh [CONFIG] [N] [WORK]
#     CONFIG  default experiments/sweep_smoke.toml (4 points, ~1 min)
#     N       default 2 shards
#     WORK    default a fresh temporary folder (kept, and printed, at the end)
#
# Needs root (apt-get, daemons). .ci/run runs it after the tests. If the machine cannot start
# the cluster (no package, a daemon refused), it says why and exits 77, which CI reports as
# skipped; a cluster result that differs from the single-process one exits 1.
set -euo pipefail
repo=$(cd "$(dirname "$0")/../.." && pwd)
config=$(realpath "${1:-$repo/experiments/sweep_smoke.toml}")
n=${2:-2}
work=${3:-$(mktemp -d /tmp/twinfault-slurm.XXXXXX)}
mkdir -p "$work"
work=$(realpath "$work")
log() { printf '[%s] %s\n' "$(date +%T)" "$*"; }
skip() {
    log "SKIPPED: cannot start a local Slurm cluster here: $*"
    exit 77
}

if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null \
    || ! command -v sbatch >/dev/null || ! command -v munged >/dev/null; then
    log "installing slurmctld, slurmd, slurm-client and munge from Debian's packages"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
        slurmctld slurmd slurm-client munge >"$work/apt.log" 2>&1 \
        || skip "apt-get install failed (see $work/apt.log)"
fi
log "$(slurmctld -V)"

log "building twinfault (release)"
(cd "$repo" && cargo build --release -q -p twinfault)
# Where cargo put it (CARGO_TARGET_DIR or a config's target-dir may move it out of the repo).
target_dir=$(cd "$repo" && cargo metadata --format-version 1 --no-deps \
    | python3 -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')
export TWINFAULT="$target_dir/release/twinfault"
[[ -x "$TWINFAULT" ]] || { echo "no binary at $TWINFAULT" >&2; exit 1; }

# MUNGE authenticates slurmd and the commands to slurmctld.
started_munge=0
if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
    log "starting munged"
    [[ -s /etc/munge/munge.key ]] || mungekey --create --force || skip "mungekey failed"
    mkdir -p /run/munge /var/lib/munge /var/log/munge
    chown munge:munge /run/munge /var/lib/munge /var/log/munge /etc/munge/munge.key
    runuser -u munge -- /usr/sbin/munged --force || skip "munged did not start"
    started_munge=1
    for _ in $(seq 50); do munge -n 2>/dev/null | unmunge >/dev/null 2>&1 && break; sleep 0.1; done
    munge -n 2>/dev/null | unmunge >/dev/null 2>&1 || skip "munged does not answer"
fi

# Two free ports for slurmctld and slurmd (another cluster, or a stopped check's daemons, may
# hold the first ones tried).
port=16817
while (exec 3<>"/dev/tcp/127.0.0.1/$port") 2>/dev/null \
    || (exec 3<>"/dev/tcp/127.0.0.1/$((port + 1))") 2>/dev/null; do
    port=$((port + 10))
    (( port < 17817 )) || skip "no two free ports in 16817..17817"
done
host=$(hostname -s)
cpus=$(nproc)
mem=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 * 9 / 10 ))
mkdir -p "$work/etc" "$work/state" "$work/spool" "$work/log"
export SLURM_CONF="$work/etc/slurm.conf"
cat >"$SLURM_CONF" <<CONF
ClusterName=twinfault-local
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$work/state
SlurmdSpoolDir=$work/spool
SlurmctldPidFile=$work/slurmctld.pid
SlurmdPidFile=$work/slurmd.pid
SlurmctldLogFile=$work/log/slurmctld.log
SlurmdLogFile=$work/log/slurmd.log
SlurmctldPort=$port
SlurmdPort=$((port + 1))
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MpiDefault=none
ReturnToService=2
SchedulerType=sched/backfill
NodeName=$host CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=local Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF

stop() {
    log "stopping the cluster"
    local pids=()
    for f in "$work/slurmd.pid" "$work/slurmctld.pid"; do
        [[ -f "$f" ]] && pids+=("$(cat "$f")")
    done
    if [[ $started_munge == 1 && -f /run/munge/munged.pid ]]; then
        pids+=("$(cat /run/munge/munged.pid)")
    fi
    for pid in "${pids[@]}"; do kill "$pid" 2>/dev/null || true; done
    # slurmctld saves its state before it exits; wait, so its port is free for the next check.
    for _ in $(seq 50); do
        local alive=0
        for pid in "${pids[@]}"; do kill -0 "$pid" 2>/dev/null && alive=1; done
        (( alive )) || break
        sleep 0.2
    done
}
trap stop EXIT
trap 'exit 130' INT TERM HUP PIPE
log "starting slurmctld and slurmd (config $SLURM_CONF)"
slurmctld -i || skip "slurmctld did not start (see $work/log/slurmctld.log)"
slurmd || skip "slurmd did not start (see $work/log/slurmd.log)"
state=
for _ in $(seq 100); do
    state=$(sinfo -h -N -o %T 2>/dev/null | head -1 || true)
    [[ "$state" == idle* ]] && break
    sleep 0.3
done
[[ "$state" == idle* ]] || skip "the node did not come up idle (state '$state'; see $work/log)"
sinfo -N -l

cd "$work"
log "submitting $(basename "$config") as $n array tasks + collect"
submitted=$("$repo/scripts/slurm/submit.sh" "$config" "$n" "$work/cluster/runs" "$work/cluster/results")
echo "$submitted"
array=$(sed -E 's/array job ([0-9]+).*/\1/' <<<"$submitted")
collect=$(sed -E 's/.*collect job ([0-9]+).*/\1/' <<<"$submitted")
squeue
# Finished jobs stay in slurmctld's memory for MinJobAge (300 s), long enough to read their state.
states() { scontrol show job "$1" -o | grep -o 'JobState=[A-Z_]*' | sort | uniq -c | tr -s ' '; }
# A job waits while it is pending or running; a collect job whose array failed waits forever
# (DependencyNeverSatisfied), so it no longer counts.
busy() {
    scontrol show job "$1" -o 2>/dev/null | grep -v 'DependencyNeverSatisfied' \
        | grep -Eq 'JobState=(PENDING|RUNNING|COMPLETING|CONFIGURING)'
}
started=$SECONDS
while busy "$array" || busy "$collect"; do
    if (( SECONDS - started > 120 )) && ! scontrol show job "$array" -o | grep -vq 'JobState=PENDING'; then
        squeue
        skip "the array job has not started in 120 s (see $work/log/slurmd.log)"
    fi
    if (( SECONDS - started > 1800 )); then
        squeue
        echo "the jobs have not finished in 30 min" >&2
        exit 1
    fi
    sleep 2
done
log "array job $array:$(states "$array"); collect job $collect:$(states "$collect")"
for f in slurm-*.out; do echo "--- $f (last lines)"; tail -n 4 "$f"; done
if ! scontrol show job "$collect" -o | grep -q 'JobState=COMPLETED'; then
    scancel "$collect" 2>/dev/null || true
    echo "the collect job did not complete (array job:$(states "$array"))" >&2
    exit 1
fi
name=$(basename "$(ls -d "$work"/cluster/results/*/ | head -1)")
[[ -f "$work/cluster/results/$name/metrics.json" ]] || { echo "no results from collect" >&2; exit 1; }

log "the same sweep in one process"
"$TWINFAULT" --threads "$cpus" run "$config" --runs-dir "$work/single/runs" \
    --results-dir "$work/single/results" --quiet

log "comparing"
a="$work/cluster/results/$name"
b="$work/single/results/$name"
status=0
for f in predictions.csv traces.json config.resolved.toml; do
    if cmp -s "$a/$f" "$b/$f"; then echo "same  $f"; else echo "DIFFERENT $f"; status=1; fi
done
for bank in "$work"/single/runs/"$name"-*/models/bank.json; do
    point=${bank#"$work/single/runs/"}
    if cmp -s "$bank" "$work/cluster/runs/$point"; then echo "same  runs/$point"; else
        echo "DIFFERENT runs/$point"; status=1; fi
done
python3 - "$a/metrics.json" "$b/metrics.json" <<'PY' || status=1
import json, sys
def timeless(v):
    timing = lambda k: "seconds" in k or "cached" in k or k.endswith("_us") or k in ("wall_s", "real_time_factor")
    if isinstance(v, dict):
        return {k: timeless(x) for k, x in v.items() if not timing(k)}
    if isinstance(v, list):
        return [timeless(x) for x in v]
    return v
a, b = (timeless(json.load(open(p))) for p in sys.argv[1:])
print("same  metrics.json (timings aside)" if a == b else "DIFFERENT metrics.json")
sys.exit(a != b)
PY
if [[ $status == 0 ]]; then
    log "the cluster run equals the single-process run (work folder: $work)"
else
    log "the cluster run differs from the single-process run (work folder: $work)"
fi
exit $status
