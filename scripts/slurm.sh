#!/usr/bin/env bash
# Install Debian's Slurm (slurm-wlm: slurmctld, slurmd and the client commands) and MUNGE
# where they are missing: the Slurm test (tests/tomd_datasets/dataset/test_slurm.py) starts
# its own munged, slurmctld and slurmd on loopback and submits the README's array job.
# Needs apt-get (as root, or with sudo). The packages' own services are not started
# here (the test runs private daemons with a configuration of its own), and where
# installing started one, it is stopped again.
set -euo pipefail
need=(slurmctld slurmd sbatch squeue scancel scontrol munged)
missing=0
for cmd in "${need[@]}"; do
  if ! PATH="$PATH:/usr/sbin:/sbin" command -v "$cmd" >/dev/null; then missing=1; fi
done
if [ "$missing" -eq 0 ]; then
  exit 0
fi
# shellcheck source=scripts/_apt.sh
. "$(dirname "$0")/_apt.sh"
apt_install scripts/slurm.sh "Slurm (slurmctld, slurmd, the client commands) and munged, \
or the Slurm test fails" slurm-wlm munge
# where the packages' scripts started their services (a machine with an init system),
# stop them: the test's daemons use their own key, sockets, ports and state folders
for svc in slurmctld slurmd munge; do
  if command -v systemctl >/dev/null && [ -d /run/systemd/system ]; then
    $SUDO systemctl stop "$svc" >/dev/null 2>&1 || true
  elif [ -x "/etc/init.d/$svc" ]; then
    $SUDO "/etc/init.d/$svc" stop >/dev/null 2>&1 || true
  fi
done
