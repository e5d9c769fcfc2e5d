#!/usr/bin/env bash
# The Slurm job array that docs/guide.md ("Shards") shows, docs/slurm/, on a real
# one-node Slurm cluster on this machine: installs Slurm and MUNGE if missing, starts
# munged, slurmctld and slurmd (as root, with a private slurm.conf under
# $HEXROBUST_SLURM_DIR), submits a small study
# with docs/slurm/submit.sh (4 shards, then the dependent merge), and checks that the
# merged report equals an unsharded run's: instances.csv byte for byte, summary.json
# but for its run record and created_utc. Stops the daemons it started; prints PASS or FAIL.
# Needs root (apt-get, the daemons). Re-runnable: each run starts from a clean state.
# Environment: HEXROBUST_BIN (the binary to run; default: cargo build --release),
# HEXROBUST_SLURM_DIR (config, state, logs and outputs; default /tmp/hexrobust-slurm),
# HEXROBUST_SLURM_TIMEOUT_S (for the jobs to finish; default 300).
set -euo pipefail
repo="$(cd "$(dirname "$0")/../.." && pwd)"
base="${HEXROBUST_SLURM_DIR:-/tmp/hexrobust-slurm}"
timeout_s="${HEXROBUST_SLURM_TIMEOUT_S:-300}"
study="$repo/studies/robustness.toml"
shards=4
instances=40
export SLURM_CONF="$base/slurm.conf"
started_munged=""

say() { echo "slurm test: $*"; }

stop_pidfile() { # stop_pidfile FILE NAME: stop the daemon NAME whose pid FILE holds, if it runs
    local f="$1" name="$2" pid
    [ -s "$f" ] || return 0
    pid="$(cat "$f")"
    [ "$(ps -o comm= -p "$pid" 2>/dev/null)" = "$name" ] || return 0
    kill "$pid" 2>/dev/null || return 0
    for _ in $(seq 50); do
        kill -0 "$pid" 2>/dev/null || return 0
        sleep 0.2
    done
    kill -9 "$pid" 2>/dev/null || true
}

finish() {
    local rc=$?
    trap - EXIT
    if [ "$rc" -ne 0 ]; then
        for f in "$base"/work/slurm-*.out "$base"/slurmctld.log "$base"/slurmd.log; do
            [ -f "$f" ] && { echo "--- $f (last lines)"; tail -n 20 "$f"; }
        done
    fi
    stop_pidfile "$base/slurmd.pid" slurmd
    stop_pidfile "$base/slurmctld.pid" slurmctld
    [ -n "$started_munged" ] && stop_pidfile /run/munge/munged.pid munged
    if [ "$rc" -eq 0 ]; then
        echo "PASS: slurm job array (${shards} shards + dependent merge) equals the unsharded run (${SECONDS} s)"
    else
        echo "FAIL: slurm job array test (exit $rc, ${SECONDS} s)"
    fi
    exit "$rc"
}
trap finish EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

wait_for() { # wait_for SECONDS WHAT COMMAND...: until COMMAND succeeds
    local limit="$1" what="$2" end=$((SECONDS + $1))
    shift 2
    until "$@"; do
        [ "$SECONDS" -lt "$end" ] || { say "timed out after ${limit} s waiting for $what"; return 1; }
        sleep 0.5
    done
}

# --- Slurm, MUNGE and jq
missing=()
dpkg -s slurm-wlm >/dev/null 2>&1 || missing+=(slurm-wlm)
dpkg -s munge >/dev/null 2>&1 || missing+=(munge)
command -v jq >/dev/null || missing+=(jq)
if [ "${#missing[@]}" -gt 0 ]; then
    say "installing ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi
say "$(sinfo --version)"

# --- munged (kept if one already answers)
munge_ok() { munge -n </dev/null 2>/dev/null | unmunge >/dev/null 2>&1; }
if ! munge_ok; then
    if [ ! -s /etc/munge/munge.key ]; then
        mkdir -p /etc/munge
        dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
    fi
    chown munge:munge /etc/munge/munge.key
    chmod 0400 /etc/munge/munge.key
    mkdir -p /run/munge /var/lib/munge /var/log/munge
    chown munge:munge /run/munge /var/lib/munge /var/log/munge
    runuser -u munge -- /usr/sbin/munged
    started_munged=1
    wait_for 20 munged munge_ok
fi

# --- a one-node cluster: this machine as controller and node
stop_pidfile "$base/slurmd.pid" slurmd # daemons left by a run that was killed
stop_pidfile "$base/slurmctld.pid" slurmctld
rm -rf "$base"
mkdir -p "$base/state" "$base/spool" "$base/work"
host="$(hostname -s)"
cat >"$SLURM_CONF" <<CONF
ClusterName=hexrobust-test
SlurmctldHost=$host(127.0.0.1)
SlurmctldPort=6917
SlurmdPort=6918
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$base/state
SlurmdSpoolDir=$base/spool
SlurmctldPidFile=$base/slurmctld.pid
SlurmdPidFile=$base/slurmd.pid
SlurmctldLogFile=$base/slurmctld.log
SlurmdLogFile=$base/slurmd.log
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MpiDefault=none
MailProg=/bin/true
ReturnToService=2
MinJobAge=600
NodeName=$host NodeAddr=127.0.0.1 CPUs=$(nproc) State=UNKNOWN
PartitionName=test Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
slurmctld -f "$SLURM_CONF"
slurmd -f "$SLURM_CONF" -N "$host"
node_idle() { [ "$(sinfo -h -N -n "$host" -o %t 2>/dev/null)" = idle ]; }
wait_for 60 "node $host idle" node_idle
say "node $host idle with $(nproc) CPUs"

# --- hexrobust for the jobs: the release build, or HEXROBUST_BIN when given (the CI
# passes the binary `cargo test` has just built, sparing a second full build)
if [ -n "${HEXROBUST_BIN:-}" ]; then
    bin="$(realpath "$HEXROBUST_BIN")"
else
    (cd "$repo" && cargo build --release)
    bin="$(realpath "${CARGO_TARGET_DIR:-$repo/target}/release/hexrobust")"
fi
[ -x "$bin" ] || { say "no hexrobust binary at $bin"; exit 1; }
mkdir -p "$base/bin"
ln -s "$bin" "$base/bin/hexrobust"
export PATH="$base/bin:$PATH"
say "jobs run $bin"

# --- the job array and its merge, as docs/guide.md gives them
work="$base/work"
cd "$work"
ids="$(STUDY="$study" SHARDS="$shards" INSTANCES="$instances" BACKEND=cpu \
    SHARD_DIR="$work/shards" OUT="$work/merged" CPUS_PER_TASK=1 \
    "$repo/docs/slurm/submit.sh")"
read -r array merge <<<"$ids"
say "submitted array job $array and merge job $merge"
drained() { [ -z "$(squeue -h -j "$array,$merge" 2>/dev/null)" ]; }
wait_for "$timeout_s" "jobs $array and $merge" drained || { squeue -j "$array,$merge" || true; exit 1; }
# each job's state and exit code, from slurmctld (kept MinJobAge seconds)
states="$( (scontrol -o show job "$array"; scontrol -o show job "$merge") |
    awk '{ o = ""; for (i = 1; i <= NF; i++) if ($i ~ /^(JobId|ArrayTaskId|JobName|JobState|ExitCode)=/) o = o (o ? " " : "") $i; print o }')"
echo "$states" | sed 's/^/    /'
[ "$(echo "$states" | grep -c 'JobState=COMPLETED ExitCode=0:0$')" -eq $((shards + 1)) ] ||
    { say "not every job completed with exit 0"; exit 1; }

# --- the same study unsharded, and the comparison
hexrobust run "$study" --instances "$instances" --backend cpu --out "$work/whole" >/dev/null
cmp "$work/whole/instances.csv" "$work/merged/instances.csv"
# created_utc is when each file was written: the merge ran later than the whole run
diff <(jq -S 'del(.run, .created_utc)' "$work/whole/summary.json") <(jq -S 'del(.run, .created_utc)' "$work/merged/summary.json")
say "merged instances.csv equals the unsharded one byte for byte ($(($(wc -l <"$work/whole/instances.csv") - 1)) rows), summary.json but for its run record and its time"
