#!/usr/bin/env bash
# brachyfit workers as a Slurm job array: one `brachyfit-worker` per array task, each using
# its task's CPUs. Submit on a login node, e.g. 20 tasks with at most 8 running at once:
#
#   sbatch --array=0-19%8 --cpus-per-task=2 --time=08:00:00 brachyfit-worker.sbatch
#
# The coordinator's address and token file come from the environment sbatch exports
# (BRACHYFIT_COORDINATOR, BRACHYFIT_TOKEN_FILE) or from a config file of such lines:
# $BRACHYFIT_WORKER_CONFIG, else ~/.config/brachyfit/worker.env. Further arguments after
# the script's name go to `brachyfit-worker work` (e.g. --max-tasks 4 for evaluations of
# milliseconds). docs/deploy.md is the guide.
#
# Workers are stateless: the coordinator holds every run, so a task may be cancelled,
# preempted or requeued at any moment. On SIGTERM (scancel, preemption, and --signal's
# warning before the time limit) the worker stops leasing and hands its leases back;
# that takes one round trip, well within Slurm's KillWait. A task's work in progress is
# lost, not its results, and the coordinator gives the handed-back tasks to others.
#SBATCH --job-name=brachyfit-worker
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=1
#SBATCH --requeue
#SBATCH --signal=B:TERM@120
#SBATCH --open-mode=append
#SBATCH --output=brachyfit-worker-%A_%a.log
set -euo pipefail

config=${BRACHYFIT_WORKER_CONFIG:-${HOME:-/nonexistent}/.config/brachyfit/worker.env}
if [ -r "$config" ]; then
    set -a
    # shellcheck source=/dev/null
    . "$config"
    set +a
elif [ -n "${BRACHYFIT_WORKER_CONFIG:-}" ]; then
    echo "brachyfit-worker.sbatch: cannot read the config file $config" >&2
    exit 2
fi
: "${BRACHYFIT_COORDINATOR:?set it to the coordinator address, e.g. http://head-node:7070}"
: "${BRACHYFIT_TOKEN_FILE:?set it to the coordinator token file on a shared file system}"

task="${SLURM_ARRAY_JOB_ID:-${SLURM_JOB_ID:-local}}_${SLURM_ARRAY_TASK_ID:-0}"
# Problem definitions and scene bundles are cached by digest; node-local storage spares
# the shared file system, and every task of a node shares what its first one fetched.
export BRACHYFIT_CACHE="${BRACHYFIT_CACHE:-${TMPDIR:-/tmp}/brachyfit-cache-$(id -u)}"
echo "brachyfit-worker.sbatch: task $task (restart ${SLURM_RESTART_COUNT:-0}) on $(hostname)," \
    "${SLURM_CPUS_PER_TASK:-1} CPUs, coordinator $BRACHYFIT_COORDINATOR" >&2

# exec: the worker itself receives Slurm's signals; a shell in between would not pass on
# the batch step's SIGTERM.
exec "${BRACHYFIT_WORKER_BIN:-brachyfit-worker}" work \
    --name "slurm-$task-r${SLURM_RESTART_COUNT:-0}" \
    --threads "${SLURM_CPUS_PER_TASK:-1}" \
    "$@"
