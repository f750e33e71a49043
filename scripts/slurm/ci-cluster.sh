#!/usr/bin/env bash
# A real single-node Slurm cluster on this machine, for CI: installs
# slurm-wlm and munge with apt if they are missing, starts munged,
# slurmctld and slurmd in the background (recording their PIDs), submits
# examples/studies/smoke.yaml as a 3-task job array (scripts/slurm/study.sbatch)
# with `sbatch --wait`, merges the shards, runs the same study unsharded,
# checks that the two results are byte-identical (everything but work/),
# and stops the daemons it started by PID (TERM, then KILL after 10 s).
#
#   bash scripts/slurm/ci-cluster.sh [FMSCHED_BINARY]   (default: cargo build --release)
#
# Needs root (the daemons, apt). The config is written to a temporary
# directory and passed with -f / SLURM_CONF; /etc/slurm is not touched.
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$PWD
start=$(date +%s)
say() { echo "-- slurm ci $(($(date +%s) - start))s: $*"; }

if [ "$(id -u)" -ne 0 ]; then
  echo "error: $0 needs root (it starts munged, slurmctld and slurmd)" >&2
  exit 2
fi
if [ $# -ge 1 ]; then
  bin=$(realpath "$1")
else
  cargo build --release --locked
  bin=$root/target/release/fmsched
fi
[ -x "$bin" ] || { echo "error: $bin is not an executable" >&2; exit 2; }
"$bin" study --help >/dev/null 2>&1 || {
  echo "error: $bin has no study command (build it with the default features)" >&2
  exit 2
}

if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null || ! command -v munged >/dev/null; then
  say "installing slurm-wlm and munge"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends slurm-wlm munge >/dev/null
fi

tmp=$(mktemp -d /tmp/fmsched-slurm-ci.XXXXXX)
pids=()
stop_daemons() {
  local rc=$?
  # Newest first: slurmd, slurmctld, munged.
  for ((i = ${#pids[@]} - 1; i >= 0; i--)); do
    local p=${pids[i]}
    kill -TERM "$p" 2>/dev/null || continue
    for _ in $(seq 1 100); do
      kill -0 "$p" 2>/dev/null || break
      sleep 0.1
    done
    kill -KILL "$p" 2>/dev/null || true
    wait "$p" 2>/dev/null || true
  done
  if [ $rc -ne 0 ]; then
    for f in "$tmp"/slurmctld.log "$tmp"/slurmd.log "$tmp"/out/*.out; do
      [ -f "$f" ] && { echo "== $f (last lines)"; tail -n 30 "$f"; }
    done
  fi
  rm -rf "$tmp"
  exit $rc
}
trap stop_daemons EXIT

# munge: the key exists after install; the socket directory does not.
if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
  [ -f /etc/munge/munge.key ] || mungekey --create
  chown munge:munge /etc/munge/munge.key && chmod 0400 /etc/munge/munge.key
  mkdir -p /run/munge /var/lib/munge /var/log/munge
  chown munge:munge /run/munge /var/lib/munge /var/log/munge
  setpriv --reuid=munge --regid=munge --init-groups munged -F >"$tmp/munged.log" 2>&1 &
  pids+=($!)
  for _ in $(seq 1 50); do
    munge -n 2>/dev/null | unmunge >/dev/null 2>&1 && break
    sleep 0.1
  done
  munge -n | unmunge >/dev/null
fi
say "munge works"

host=$(hostname -s)
cpus=$(nproc)
mem=$(( $(awk '/MemTotal/ {print int($2 / 1024)}' /proc/meminfo) * 8 / 10 ))
mkdir -p "$tmp/state" "$tmp/spool" "$tmp/out"
export SLURM_CONF=$tmp/slurm.conf
cat >"$SLURM_CONF" <<CONF
ClusterName=fmsched-ci
SlurmctldHost=$host
SlurmUser=root
AuthType=auth/munge
StateSaveLocation=$tmp/state
SlurmdSpoolDir=$tmp/spool
SlurmctldPidFile=$tmp/slurmctld.pid
SlurmdPidFile=$tmp/slurmd.pid
SlurmctldLogFile=$tmp/slurmctld.log
SlurmdLogFile=$tmp/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
JobAcctGatherType=jobacct_gather/none
MpiDefault=none
MailProg=/bin/true
ReturnToService=2
NodeName=$host CPUs=$cpus Sockets=1 CoresPerSocket=$cpus ThreadsPerCore=1 RealMemory=$mem State=UNKNOWN
PartitionName=ci Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
slurmctld -D -c -f "$SLURM_CONF" >"$tmp/slurmctld.stdout" 2>&1 &
pids+=($!)
slurmd -D -f "$SLURM_CONF" >"$tmp/slurmd.stdout" 2>&1 &
pids+=($!)
for _ in $(seq 1 60); do
  sinfo -h -o %t 2>/dev/null | grep -qx idle && break
  sleep 0.5
done
sinfo -h -o %t | grep -qx idle || { echo "error: the Slurm node did not become idle" >&2; sinfo >&2 || true; exit 1; }
say "slurmctld (PID ${pids[-2]}) and slurmd (PID ${pids[-1]}) up, node $host idle"

spec=examples/studies/smoke.yaml
shards=3
FMSCHED=$bin sbatch --wait --array=0-$((shards - 1)) --cpus-per-task=1 --mem=1G \
  --chdir="$root" --output="$tmp/out/%A_%a.out" --export=ALL \
  scripts/slurm/study.sbatch "$spec" "$tmp/array" >"$tmp/sbatch.txt"
say "job array done: $(cat "$tmp/sbatch.txt")"
for i in $(seq 0 $((shards - 1))); do
  [ -f "$tmp/array/shard-$i/runs.txt" ] || { echo "error: task $i wrote no shard" >&2; exit 1; }
done
"$bin" study merge "$tmp"/array/shard-* --out "$tmp/merged" >/dev/null
say "merged"
"$bin" study "$spec" --out "$tmp/whole" >/dev/null 2>"$tmp/whole.log" || { cat "$tmp/whole.log"; exit 1; }
say "unsharded run done"
diff -r -x work "$tmp/whole" "$tmp/merged"
n=$(find "$tmp/merged" -path "$tmp/merged/work" -prune -o -type f -print | wc -l)
say "OK: the merged 3-task Slurm array and the unsharded study are byte-identical ($n files)"
