#!/usr/bin/env bash
# Starts a real single-node Slurm on this machine (Debian's slurm-wlm and munge, no systemd) for
# the campaign's Slurm-executor test, and waits until `sinfo` shows the node idle.
#
#   bash scripts/ci-slurm.sh          # idempotent: a running slurmctld/slurmd is kept
#
# The node's CPUs and RealMemory are read from this machine at run time. Jobs run as the
# submitting user (root in CI). No accounting database: the campaign waits with `squeue` and
# reads each array task's exit status from a file; jobcomp/filetxt records finished jobs too.
set -euo pipefail

if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null || ! command -v munged >/dev/null; then
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge >/dev/null
fi

host=$(hostname -s)
cpus=$(nproc)
# Leave the OS some room; slurmd refuses a RealMemory above what it measures.
mem=$(awk '/MemTotal/ {m = int($2 / 1024) - 1024; if (m < 512) m = 512; print m}' /proc/meminfo)
conf_dir=/etc/slurm
state=/var/spool/slurmctld
spool=/var/spool/slurmd
logs=/var/log/slurm
mkdir -p "$conf_dir" "$state" "$spool" "$logs" /run/munge /var/lib/munge /var/log/munge

# munge: a key owned by munge, then the daemon as munge.
if [ ! -s /etc/munge/munge.key ]; then
  if command -v mungekey >/dev/null; then
    mungekey --create --keyfile=/etc/munge/munge.key
  else
    dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
  fi
fi
chown -R munge:munge /etc/munge /run/munge /var/lib/munge /var/log/munge
chmod 0400 /etc/munge/munge.key
chmod 0755 /run/munge
if ! pgrep -x munged >/dev/null; then
  runuser -u munge -- /usr/sbin/munged
fi

cat > "$conf_dir/slurm.conf" <<CONF
ClusterName=flowgate-ci
SlurmctldHost=${host}(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=${state}
SlurmdSpoolDir=${spool}
SlurmctldPidFile=/run/slurmctld.pid
SlurmdPidFile=/run/slurmd.pid
SlurmctldLogFile=${logs}/slurmctld.log
SlurmdLogFile=${logs}/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerParameters=batch_sched_delay=0,sched_min_interval=0
JobCompType=jobcomp/filetxt
JobCompLoc=${logs}/jobcomp.log
ReturnToService=2
MpiDefault=none
NodeName=${host} NodeAddr=127.0.0.1 CPUs=${cpus} RealMemory=${mem} State=UNKNOWN
PartitionName=debug Nodes=${host} Default=YES MaxTime=INFINITE State=UP
CONF

if ! pgrep -x slurmctld >/dev/null; then
  slurmctld
fi
if ! pgrep -x slurmd >/dev/null; then
  slurmd
fi

for _ in $(seq 1 60); do
  if sinfo -h -o '%T' 2>/dev/null | grep -qx 'idle'; then
    sinfo
    exit 0
  fi
  # A node left down by an earlier run comes back with an explicit resume.
  if sinfo -h -o '%T' 2>/dev/null | grep -qE '^(down|drained|drain)'; then
    scontrol update nodename="$host" state=resume 2>/dev/null || true
  fi
  sleep 1
done
echo "ci-slurm: the node did not become idle; sinfo says:" >&2
sinfo >&2 || true
tail -n 30 "$logs/slurmctld.log" "$logs/slurmd.log" >&2 || true
exit 1
