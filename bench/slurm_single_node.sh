#!/usr/bin/env bash
# A real single-node Slurm cluster on this machine, and a tiny campaign on it:
# a job array of 2 shards x 2 patients, then a merge job that waits for the
# array (--dependency=afterok), and the merged campaign.json compared with a
# local run of the same campaign (wall times aside). Issue 11, "Beyond one
# machine"; docs/slurm.md explains the scripts it submits.
#
#   sudo bench/slurm_single_node.sh            # or as root; opt-in in .ci/run with SONOTREE_SLURM=1
#
# It installs Debian's slurm-wlm and munge with apt-get, writes a minimal
# slurm.conf (one node, this host, cons_tres, no accounting) under
# /etc/slurm, starts munged, slurmctld and slurmd, and stops the daemons it
# started when it ends. The campaign runs the release binary (built first).
# Exit 0 when the merged result equals the local one.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$ROOT/target}
BIN=$CARGO_TARGET_DIR/release/sonotree
WORK=${SONOTREE_SLURM_WORK:-/tmp/sonotree-slurm}
SHARDS=2
PER_SHARD=2
RUNS=$((SHARDS * PER_SHARD))
ARGS=(procedures/femoral_doppler_scan.yaml --population scenarios/populations/femoral.yaml
      --runs "$RUNS" --seed 5 --set scan_length=20mm)
started_at=$(date +%s)

if [ "$(id -u)" != 0 ]; then
    echo "slurm_single_node.sh: run as root (it installs packages and starts daemons)" >&2
    exit 2
fi

cargo build --release --quiet

if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
    echo "== installing slurm-wlm and munge"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge >/dev/null
fi

HOST=$(hostname -s)
CPUS=$(nproc)
MEM=$(awk '/MemTotal/ { print int($2 / 1024 * 0.8) }' /proc/meminfo)
echo "== slurm.conf for one node: $HOST, $CPUS CPUs, $MEM MB"
mkdir -p /etc/slurm /var/spool/slurmctld /var/spool/slurmd /var/log/slurm /run/munge /var/lib/munge /var/log/munge
cat > /etc/slurm/slurm.conf <<EOF
# Written by sonotree's bench/slurm_single_node.sh: one node, no accounting.
ClusterName=sonotree
SlurmctldHost=$HOST
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=/var/spool/slurmctld
SlurmdSpoolDir=/var/spool/slurmd
SlurmctldPidFile=/run/slurmctld.pid
SlurmdPidFile=/run/slurmd.pid
SlurmctldLogFile=/var/log/slurm/slurmctld.log
SlurmdLogFile=/var/log/slurm/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
ReturnToService=2
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SlurmctldTimeout=30
SlurmdTimeout=30
InactiveLimit=0
MinJobAge=300
NodeName=$HOST CPUs=$CPUS RealMemory=$MEM State=UNKNOWN
PartitionName=campaign Nodes=$HOST Default=YES MaxTime=INFINITE State=UP
EOF
# No cgroup.conf: slurm 22.05 has no "disabled" cgroup plugin, and its
# autodetected one loads here (only proctrack/linuxproc and task/none are used).

STARTED=()
# Stop the daemons this script started (by the pids their pid files give),
# unless SONOTREE_SLURM_KEEP=1 asks to keep the cluster up.
cleanup() {
    [ "${SONOTREE_SLURM_KEEP:-0}" = 1 ] && return
    for p in "${STARTED[@]}"; do
        [ -n "$p" ] && kill "$p" 2>/dev/null || true
    done
}
trap cleanup EXIT

if [ ! -s /etc/munge/munge.key ]; then
    mkdir -p /etc/munge
    dd if=/dev/urandom bs=1 count=1024 of=/etc/munge/munge.key status=none
fi
chown -R munge:munge /etc/munge /var/lib/munge /var/log/munge /run/munge 2>/dev/null || true
chmod 0400 /etc/munge/munge.key
chmod 0700 /etc/munge
if ! pgrep -x munged >/dev/null; then
    echo "== starting munged"
    runuser -u munge -- /usr/sbin/munged --force
    sleep 1
    STARTED+=("$(cat /run/munge/munged.pid 2>/dev/null || true)")
fi
munge -n | unmunge >/dev/null
if ! pgrep -x slurmctld >/dev/null; then
    echo "== starting slurmctld"
    slurmctld -c -i
    sleep 2
    STARTED+=("$(cat /run/slurmctld.pid 2>/dev/null || true)")
fi
if ! pgrep -x slurmd >/dev/null; then
    echo "== starting slurmd"
    slurmd -c
    sleep 1
    pgrep -x slurmd >/dev/null || { echo "slurmd did not start:" >&2; tail -n 20 /var/log/slurm/slurmd.log >&2; exit 1; }
    STARTED+=("$(cat /run/slurmd.pid 2>/dev/null || true)")
fi
for _ in $(seq 1 30); do
    sinfo -h -o %t 2>/dev/null | grep -qE '^(idle|mix|alloc)' && break
    sleep 1
done
scontrol update nodename="$HOST" state=resume 2>/dev/null || true
sinfo

rm -rf "$WORK"
mkdir -p "$WORK"
echo "== submitting the array ($SHARDS shards x $PER_SHARD patients) and the merge"
ARRAY=$(sbatch --parsable --array=1-$SHARDS --cpus-per-task=1 --output="$WORK/shard-%a.log" \
    --export=ALL,SONOTREE_BIN="$BIN",SONOTREE_OUT="$WORK",SONOTREE_SHARDS=$SHARDS \
    --chdir="$ROOT" bench/slurm/campaign_shard.sbatch "${ARGS[@]}")
MERGE=$(sbatch --parsable --dependency=afterok:"$ARRAY" --output="$WORK/merge.log" \
    --export=ALL,SONOTREE_BIN="$BIN",SONOTREE_OUT="$WORK",SONOTREE_SHARDS=$SHARDS \
    --chdir="$ROOT" bench/slurm/campaign_merge.sbatch)
echo "array job $ARRAY, merge job $MERGE"

echo "== the same campaign locally"
"$BIN" campaign "${ARGS[@]}" --jobs 1 --out "$WORK/local" 2>"$WORK/local.log"

for _ in $(seq 1 300); do
    info=$(scontrol show job "$MERGE" 2>/dev/null || true)
    state=$(echo "$info" | sed -n 's/.*JobState=\([A-Z_]*\).*/\1/p' | head -1)
    if echo "$info" | grep -q 'Reason=DependencyNeverSatisfied'; then
        echo "a shard failed, so the merge job $MERGE can never run:" >&2
        cat "$WORK"/shard-*.log >&2 || true
        scancel "$MERGE" || true
        exit 1
    fi
    case "$state" in
        COMPLETED) break ;;
        FAILED|CANCELLED|TIMEOUT|NODE_FAIL|OUT_OF_MEMORY)
            echo "merge job $MERGE ended $state" >&2
            cat "$WORK"/shard-*.log "$WORK"/merge.log >&2 || true
            exit 1 ;;
    esac
    sleep 1
done
if [ "${state:-}" != COMPLETED ]; then
    echo "merge job $MERGE did not complete in 300 s (state ${state:-unknown})" >&2
    squeue >&2 || true
    exit 1
fi
sacct >/dev/null 2>&1 || true

python3 - "$WORK/merged/campaign.json" "$WORK/local/campaign.json" <<'EOF'
import json, sys
def strip(v):
    if isinstance(v, dict):
        return {k: strip(x) for k, x in v.items() if k != "wall_time_s"}
    if isinstance(v, list):
        return [strip(x) for x in v]
    return v
merged, local = (strip(json.load(open(p))) for p in sys.argv[1:3])
if merged != local:
    print("the merged Slurm campaign differs from the local run", file=sys.stderr)
    sys.exit(1)
runs = merged["runs"]
print(f"merged campaign of {len(runs)} runs equals the local run: " +
      ", ".join(f"{r['index']}: {r['class']}" for r in runs))
EOF
echo "== Slurm single-node check passed in $(( $(date +%s) - started_at )) s (results in $WORK)"
