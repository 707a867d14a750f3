#!/usr/bin/env bash
# A single-node Slurm cluster on this machine, for the tests and for trying
# `deconfound bench --launcher slurm` (Debian 12, without systemd):
#
#   scripts/slurm-cluster.sh up     # installs slurm-wlm and munge when missing, starts
#                                   # munged, slurmctld and slurmd; prints the SLURM_CONF to export
#   scripts/slurm-cluster.sh down   # stops them by their PIDs
#
# Everything the cluster writes (slurm.conf, logs, PID files, state) lives in
# $DECONFOUND_SLURM_DIR (default /tmp/deconfound-slurm); slurmctld listens on
# $DECONFOUND_SLURM_PORT (default 6817) and slurmd on the port after it. On failure it
# prints the failing daemon's last log line and exits non-zero.
set -euo pipefail

dir="${DECONFOUND_SLURM_DIR:-/tmp/deconfound-slurm}"
conf="$dir/slurm.conf"
port="${DECONFOUND_SLURM_PORT:-6817}"
sudo=""
if [ "$(id -u)" -ne 0 ]; then sudo="sudo"; fi

fail() {
  echo "error: $*" >&2
  exit 1
}

install_missing() {
  local missing=()
  for p in slurm-wlm munge; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  if ((${#missing[@]})); then
    echo "installing ${missing[*]} ..." >&2
    $sudo apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >&2
  fi
}

# The last line of log $1 that says something went wrong (else its last line).
last_error() {
  [ -f "$1" ] || { echo "no log at $1"; return; }
  grep -iE "error|fatal" "$1" | tail -n 1 | grep . || tail -n 1 "$1"
}

alive() {
  [ -f "$1" ] && kill -0 "$(cat "$1")" 2>/dev/null
}

# Fails unless daemon $1 (PID file $2, log $3) runs and its log says nothing fatal: a
# daemon forks before it binds its port, and may end just after.
check_running() {
  if ! alive "$2" || grep -q "fatal" "$3" 2>/dev/null; then
    fail "$1 did not start: $(last_error "$3")"
  fi
}

# Waits up to 10 s for daemon $1 to write its PID file, then checks it.
wait_started() {
  for _ in $(seq 50); do
    alive "$2" && break
    grep -q "fatal" "$3" 2>/dev/null && break
    sleep 0.2
  done
  check_running "$@"
}

write_conf() {
  local host cpus
  host="$(hostname -s)"
  cpus="$(nproc)"
  mkdir -p "$dir/state" "$dir/spool" "$dir/log"
  cat >"$conf" <<EOF
# Written by scripts/slurm-cluster.sh: one node, this machine.
ClusterName=deconfound
SlurmctldHost=$host
SlurmUser=root
SlurmctldPort=$port
SlurmdPort=$((port + 1))
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
MpiDefault=none
ReturnToService=2
SchedulerType=sched/backfill
JobCompType=jobcomp/none
AccountingStorageType=accounting_storage/none
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
NodeName=$host CPUs=$cpus State=UNKNOWN
PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP
EOF
}

up() {
  install_missing
  mkdir -p "$dir"
  # munged: reuse one that answers, else start ours (it warns that its folders are
  # "insecure" when run as root, and goes on).
  if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
    $sudo mkdir -p /run/munge /var/log/munge /var/lib/munge
    $sudo munged --force --pid-file="$dir/munged.pid" --log-file="$dir/munged.log" \
      || fail "munged did not start: $(last_error "$dir/munged.log")"
    for _ in $(seq 50); do
      munge -n 2>/dev/null | unmunge >/dev/null 2>&1 && break
      sleep 0.1
    done
    munge -n | unmunge >/dev/null 2>&1 || fail "munged does not answer: $(last_error "$dir/munged.log")"
  fi
  if alive "$dir/slurmctld.pid" && alive "$dir/slurmd.pid"; then
    echo "the cluster is up already (SLURM_CONF=$conf)" >&2
  else
    down_daemons
    write_conf
    : >"$dir/log/slurmctld.log"
    : >"$dir/log/slurmd.log"
    # -i: ignore the state of an earlier run. Both fork into daemons and write their PID files.
    $sudo env SLURM_CONF="$conf" slurmctld -i || fail "slurmctld did not start: $(last_error "$dir/log/slurmctld.log")"
    wait_started slurmctld "$dir/slurmctld.pid" "$dir/log/slurmctld.log"
    $sudo env SLURM_CONF="$conf" slurmd || fail "slurmd did not start: $(last_error "$dir/log/slurmd.log")"
    wait_started slurmd "$dir/slurmd.pid" "$dir/log/slurmd.log"
  fi
  export SLURM_CONF="$conf"
  # The node answers idle within seconds.
  local state=""
  for _ in $(seq 60); do
    check_running slurmctld "$dir/slurmctld.pid" "$dir/log/slurmctld.log"
    check_running slurmd "$dir/slurmd.pid" "$dir/log/slurmd.log"
    state="$(sinfo --noheader --format=%T 2>/dev/null | head -n 1 || true)"
    case "$state" in idle | mixed | allocated) break ;; esac
    sleep 0.5
  done
  case "$state" in
    idle | mixed | allocated) ;;
    *) fail "the node is '${state:-unknown}' after 30 s: $(last_error "$dir/log/slurmd.log")" ;;
  esac
  check_running slurmctld "$dir/slurmctld.pid" "$dir/log/slurmctld.log"
  check_running slurmd "$dir/slurmd.pid" "$dir/log/slurmd.log"
  echo "the cluster is up: export SLURM_CONF=$conf" >&2
}

# Stops a daemon by its PID file and waits for it to end.
stop() {
  local pidfile="$1"
  alive "$pidfile" || { rm -f "$pidfile"; return 0; }
  local pid
  pid="$(cat "$pidfile")"
  $sudo kill "$pid" 2>/dev/null || true
  for _ in $(seq 100); do
    kill -0 "$pid" 2>/dev/null || break
    sleep 0.1
  done
  kill -0 "$pid" 2>/dev/null && $sudo kill -9 "$pid" 2>/dev/null || true
  rm -f "$pidfile"
}

down_daemons() {
  stop "$dir/slurmd.pid"
  stop "$dir/slurmctld.pid"
}

down() {
  down_daemons
  # Only the munged this script started.
  stop "$dir/munged.pid"
  echo "the cluster is down" >&2
}

case "${1:-}" in
  up) up ;;
  down) down ;;
  *) fail "usage: scripts/slurm-cluster.sh up|down" ;;
esac
