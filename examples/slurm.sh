#!/bin/bash
# One sweep over several machines under SLURM: one task per machine, each running
# `python -m jaxloc.sweep` with --detect-cluster, so that jax.distributed takes the
# coordinator (the first node), the number of processes and each one's id from srun.
#
#   sbatch examples/slurm.sh                    # the paper grid-world sweep
#   sbatch examples/slurm.sh --resume           # continue it after a failure or a timeout
#   SWEEP=sonar OUT=$PWD/runs/sonar sbatch examples/slurm.sh
#
# Process 0 (on the first node) writes the results and checkpoints to $OUT (by default
# runs/SWEEP, beside the committed results/, which a new run would not replace without
# --force); the other nodes need the code and the sweep file only. Run it from the
# repository's folder.
#SBATCH --job-name=jaxloc
#SBATCH --nodes=4
#SBATCH --ntasks-per-node=1
#SBATCH --cpus-per-task=32
#SBATCH --time=04:00:00
#SBATCH --output=%x-%j.out

set -euo pipefail

# jaxloc's virtual environment, on a file system that every node sees.
source "${JAXLOC_VENV:-$PWD/.venv}/bin/activate"

# One CPU device per core of the task (os.cpu_count() would count the node's cores).
export XLA_FLAGS="--xla_force_host_platform_device_count=${SLURM_CPUS_PER_TASK}"

srun python -m jaxloc.sweep "${SWEEP:-grid_world}" --out "${OUT:-$PWD/runs/${SWEEP:-grid_world}}" \
    --detect-cluster --connect-timeout 300 "$@"
